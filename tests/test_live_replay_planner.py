"""teleop-replay --live against a real planner service over zenoh: it starts publishing only once planner/status
says following, so no recorded target goes into the arms' start walk (where the planner would supersede it), and a
replay that joins a planner already following starts from the status's repeat."""

from __future__ import annotations

import threading
import time

import pytest
from support import free_port, replayed_circle
from test_planner_service import CELL, FakeDriver, RunningPlanner

from kinematics.cell_model import CellModel
from schemas.messages import PayloadTarget, PlannerStatus
from services.planner.live_replay import live_replay
from services.planner.service import STATUS_REPEAT_S, PlannerServiceConfig
from services.runtime.bus import BusConfig, TypedSubscriber, open_session


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    n = 60
    return replayed_circle(tmp_path_factory.mktemp("live_replay"), CELL, "B", n), n


def test_a_live_replay_waits_for_the_planner_to_follow(short_log):
    log, n = short_log
    cell = CellModel.load(CELL)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(rendezvous=endpoint)
    with open_session(bus) as session:
        targets: list[tuple[int, PayloadTarget]] = []
        statuses: list[PlannerStatus] = []
        subs = [
            TypedSubscriber(session, "payload_target", CELL, lambda m: targets.append((time.time_ns(), m))),
            TypedSubscriber(session, "planner_status", CELL, statuses.append),
        ]
        driver = FakeDriver(session, cell)
        driver.start()
        first: dict = {}
        early = threading.Thread(
            target=lambda: first.update(live_replay(log, bus, wait_for=("planner",), wait_timeout_s=90)), daemon=True
        )
        early.start()  # before the planner is up: it has to wait for the token, then for the walk's end
        planner = RunningPlanner(PlannerServiceConfig(cell=CELL, scenario="B", bus=bus), cell)
        try:
            early.join(120)
            assert not early.is_alive() and first["published"] == n
            following = next(s for s in statuses if s.phase == "following" and not s.repeat)
            assert [s.phase for s in statuses if not s.repeat] == ["walking", "following"]
            assert len(targets) == n and min(t for t, _ in targets) >= following.header.stamp_ns

            # joined late: no status change comes any more, only the repeat (every STATUS_REPEAT_S), well in time
            late = live_replay(log, bus, wait_for=("planner",), wait_timeout_s=10 * STATUS_REPEAT_S)
            assert late["published"] == n
            assert any(s.repeat and s.phase == "following" for s in statuses)
        finally:
            planner.stop()
            driver.close()  # its thread joined before the session closes: a put in flight then raised in it
            for s in subs:
                s.undeclare()
