"""Every message refuses NaN and inf in every float field, every model is bounded, and a consumer refuses a
payload over its topic's bound before decoding it: over real zenoh sessions, counted, later messages still read."""

from __future__ import annotations

import json

import pytest
import zenoh
from support import free_port, until

from schemas.bounds import MAX_JOINTS, MAX_NAME_LENGTH, FiniteModel, UnboundedField, max_json_bytes
from schemas.geometry import Pose
from schemas.messages import (
    ArmDiagnostics,
    BridgeDiagnostics,
    ControllerState,
    HandleTarget,
    Header,
    JointCommand,
    JointState,
    PayloadTarget,
    PlannerControl,
    PlannerDiagnostics,
    PlannerStatus,
    SimulatorDiagnostics,
)
from schemas.topics import TOPICS, topic
from services.runtime.bus import BusConfig, LatestSubscriber, TypedPublisher, TypedSubscriber, open_session

CELL = "testcell"
H = Header(seq=3, stamp_ns=1_700_000_000_000_000_000)
POSE = Pose.from_xyz_quat((0.1, -0.2, 0.3), (0.0, 0.0, 0.0, 1.0))
NAMES = [f"joint_{i}" for i in range(6)]
Q = [0.1 * i for i in range(6)]
ARM = ArmDiagnostics(
    arm="a",
    manipulability=0.05,
    pos_err_m=1e-5,
    rot_err_rad=1e-4,
    free_angle_rad=0.2,
    iterations=2,
    solve_time_us=80.0,
)

# One message of every registry model, with every float field set.
SAMPLES = {
    "controller": ControllerState(
        header=H, pose=POSE, grip=0.5, trigger=0.0, tracked=True, sender_seq=1, sender_stamp_ns=2
    ),
    "payload_target": PayloadTarget(header=H, pose=POSE, origin_stamp_ns=5),
    "handle_target": HandleTarget(header=H, arm="a", pose=POSE, step=1),
    "command": JointCommand(header=H, arm="a", names=NAMES, q=Q, dq=Q, scenario="C", step=1),
    "state": JointState(header=H, arm="a", names=NAMES, q=Q, dq=Q),
    "planner_diagnostics": PlannerDiagnostics(
        header=H, step=1, scenario="B", frame_time_us=120.0, arms=[ARM, ARM], guard_scale=0.5
    ),
    "bridge_diagnostics": BridgeDiagnostics(header=H, accepted=4, dropped={"stale": 1}),
    "planner_control": PlannerControl(scenario="A"),
    "simulator_diagnostics": SimulatorDiagnostics(header=H, applied=3, refused={"too_fast": 2}, last_refusal="a: x"),
    "planner_status": PlannerStatus(
        header=H, phase="following", cause="start", step=0, walk_rad=3.08, walk_s=2.5, walk_commands=360
    ),
}


def _number_paths(node, path=()):
    if isinstance(node, (int, float)) and not isinstance(node, bool):
        yield path
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from _number_paths(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _number_paths(v, (*path, i))


def _json_with(data: dict, path: tuple, token: str) -> bytes:
    marker = "__MARKER__"
    node = data = json.loads(json.dumps(data))
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = marker
    return json.dumps(data).replace(f'"{marker}"', token).encode()


def test_every_registry_model_is_a_finite_model_with_a_size_bound():
    assert set(SAMPLES) == set(TOPICS)
    for name, t in TOPICS.items():
        assert issubclass(t.model, FiniteModel), name
        assert isinstance(SAMPLES[name], t.model)
        assert len(SAMPLES[name].model_dump_json()) < t.max_bytes, name


@pytest.mark.parametrize("name", sorted(SAMPLES))
@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400", '"nan"', '"inf"'])
def test_no_number_field_takes_nan_or_inf(name, token):
    model, data = type(SAMPLES[name]), SAMPLES[name].model_dump(mode="json")
    paths = list(_number_paths(data))
    assert paths or name == "planner_control"
    for path in paths:
        with pytest.raises(ValueError):
            model.model_validate_json(_json_with(data, path, token))


def test_python_construction_refuses_non_finite_values_too():
    with pytest.raises(ValueError, match="finite"):
        JointState(header=H, arm="a", names=["j"], q=[float("nan")], dq=[0.0])
    with pytest.raises(ValueError, match="finite"):
        ArmDiagnostics(**(ARM.model_dump() | {"pos_err_m": float("inf")}))


def test_the_largest_legal_message_fits_its_bound_and_more_joints_do_not():
    names = ["j" * MAX_NAME_LENGTH + str(i) for i in range(MAX_JOINTS)]
    names = [n[-MAX_NAME_LENGTH:] for n in names]
    big = JointCommand(
        header=Header(seq=2**63 - 1, stamp_ns=2**63 - 1),
        arm="a" * MAX_NAME_LENGTH,
        names=names,
        q=[-2.2250738585072014e-308] * MAX_JOINTS,
        dq=[-1.7976931348623157e308] * MAX_JOINTS,
        scenario="C",
        step=2**63 - 1,
        target_seq=2**63 - 1,
        origin_stamp_ns=2**63 - 1,
    )
    assert len(big.model_dump_json()) <= topic("command").max_bytes // 2
    with pytest.raises(ValueError):
        JointCommand(**(big.model_dump() | {"q": [0.0] * (MAX_JOINTS + 1)}))
    with pytest.raises(ValueError):
        Header(seq=2**63, stamp_ns=0)


def test_a_model_with_an_unbounded_field_has_no_size_bound():
    class Loose(FiniteModel):
        items: list[float]

    with pytest.raises(UnboundedField, match="items"):
        max_json_bytes(Loose)


@pytest.fixture
def pair():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with (
        open_session(BusConfig(listen=(endpoint,), rendezvous=None)) as a,
        open_session(BusConfig(listen=(), connect=(endpoint,), rendezvous=None)) as b,
    ):
        yield a, b


def _state(pub: TypedPublisher, x: float) -> JointState:
    return JointState(header=pub.next_header(), arm="a", names=["j"], q=[x], dq=[0.0])


def test_oversized_and_non_finite_payloads_are_dropped_before_decoding_and_counted(pair):
    a, b = pair
    got: list[JointState] = []
    key = topic("state").key(CELL, "a")
    with (
        TypedSubscriber(b, "state", CELL, got.append, arm="*") as sub,
        TypedPublisher(a, "state", CELL, "a", congestion_control=zenoh.CongestionControl.BLOCK) as pub,
    ):
        assert until(lambda: (pub.put(_state(pub, 0.0)) or True) and bool(got), 10.0, poll=0.05)
        before = len(got)
        # a state of a million joints (9 MB), and a valid state padded with 1 MB of whitespace
        huge = {"header": {"seq": 1, "stamp_ns": 1}, "arm": "a", "names": ["j"] * 10**6, "q": [0.0] * 10**6}
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}  # a busy machine may drop a 9 MB put
        a.put(key, json.dumps(huge | {"dq": [0.0] * 10**6}).encode(), **block)
        a.put(key, _state(pub, 0.5).model_dump_json().encode() + b" " * 2**20, **block)
        a.put(key, b'{"header": {"seq": 1, "stamp_ns": 1}, "arm": "a", "names": ["j"], "q": [NaN], "dq": [0]}', **block)
        good = _state(pub, 0.25)
        pub.put(good)
        assert until(lambda: len(got) > before and got[-1] == good)
        assert until(lambda: sub.stats.decode_errors == 3)
        assert sub.stats.oversized == 2 and sub.stats.callback_errors == 0
        assert all(m.q[0] in (0.0, 0.25) for m in got)


def test_latest_subscriber_refuses_an_oversized_payload_and_keeps_the_last_good_one(pair):
    a, b = pair
    key = topic("payload_target").key(CELL)
    with LatestSubscriber(b, "payload_target", CELL) as sub, TypedPublisher(a, "payload_target", CELL) as pub:
        good = PayloadTarget(header=pub.next_header(), pose=POSE)
        assert until(lambda: (pub.put(good) or True) and sub.wait(0.05) is not None, 10.0)
        a.put(key, b"[" * 100_000)
        assert until(lambda: sub.take() is None and sub.stats.oversized == 1)
        assert sub.latest == good
