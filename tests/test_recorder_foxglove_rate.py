"""How often the recorder draws the 3D channels (services/recorder/foxglove_rate.py): a planner step whole or not
at all, at most one step and one payload target per period of their stamps, the newest held-back one handed back
unless a later one was drawn, and every message of other topics through."""

from __future__ import annotations

from schemas.geometry import Pose
from schemas.messages import HandleTarget, Header, JointCommand, JointState, PayloadTarget
from services.recorder.foxglove_rate import FoxgloveRate

MS = 1_000_000
ARMS = ("a", "b")


def step_messages(step: int, stamp_ns: int) -> list[tuple[str, str, JointCommand | HandleTarget]]:
    header = Header(seq=step, stamp_ns=stamp_ns)
    out: list[tuple[str, str, JointCommand | HandleTarget]] = []
    for arm in ARMS:
        out.append(
            (
                "command",
                arm,
                JointCommand(header=header, arm=arm, names=["j"], q=[0.0], dq=[0.0], scenario="C", step=step),
            )
        )
    for arm in ARMS:
        out.append(("handle_target", arm, HandleTarget(header=header, arm=arm, pose=Pose(), step=step)))
    return out


def feed_steps(rate: FoxgloveRate, stamps_ms: list[float]) -> list[int]:
    """The steps drawn, each checked to be drawn whole."""
    drawn = []
    for k, ms in enumerate(stamps_ms):
        verdicts = {rate(t, arm, msg, int(ms * MS)) for t, arm, msg in step_messages(k, int(ms * MS))}
        assert len(verdicts) == 1  # a step is one group: all of its messages, or none
        if verdicts.pop():
            drawn.append(k)
    return drawn


def test_one_step_per_period_of_stamps_and_each_step_whole():
    rate = FoxgloveRate(5 * MS)
    assert feed_steps(rate, [float(ms) for ms in range(12)]) == [0, 5, 10]  # 1 kHz steps: every 5th
    assert rate.skipped["steps"] == 8  # 1-4 and 6-9 were superseded while held; 11 is still held
    held = rate.take_pending()
    assert [(t, m.step) for t, _, m, _ in held] == [("command", 11)] * 2 + [("handle_target", 11)] * 2
    assert rate.take_pending() == []  # handed back once


def test_a_step_drawn_after_its_hold_passes_the_rest_of_its_messages():
    rate = FoxgloveRate(5 * MS)
    feed_steps(rate, [0.0])
    first, *rest = step_messages(1, 1 * MS)
    assert not rate(first[0], first[1], first[2], MS)
    assert len(rate.take_pending()) == 1  # the flush came in the middle of the step
    assert all(rate(t, arm, msg, MS) for t, arm, msg in rest)


def test_a_144_hz_stream_is_drawn_entirely_and_a_restart_starts_over():
    rate = FoxgloveRate(5 * MS)
    stamps = [k * 1000 / 144 for k in range(20)]
    assert feed_steps(rate, stamps) == list(range(20))
    restarted = FoxgloveRate(5 * MS)
    assert feed_steps(restarted, [1000.0, 0.0, 1.0]) == [0, 1]  # stamps far back: a new planner's clock


def test_payload_targets_have_their_own_period_and_other_topics_always_pass():
    rate = FoxgloveRate(5 * MS)
    targets = [PayloadTarget(header=Header(seq=k, stamp_ns=k * MS), pose=Pose()) for k in range(7)]
    assert [rate("payload_target", None, t, 0) for t in targets] == [True, False, False, False, False, True, False]
    assert feed_steps(rate, [0.0, 1.0]) == [0]  # the steps' period runs apart from the targets'
    state = JointState(header=Header(seq=0, stamp_ns=0), arm="a", names=["j"], q=[0.0], dq=[0.0])
    assert all(rate("state", "a", state, 0) for _ in range(10))
    pending = rate.take_pending()
    assert [m.header.seq for _, _, m, _ in pending if isinstance(m, PayloadTarget)] == [6]
    assert rate.skipped == {"steps": 0, "payload_targets": 4}
