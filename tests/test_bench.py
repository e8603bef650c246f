"""The bench writes the documented JSON, and its pink peer really tracks the targets (a fair comparison).

Timing is never pass/fail here: the machine is shared.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # bench/ is a top-level folder, not an installed package
    sys.path.insert(0, str(REPO))

from bench.common import payload_poses  # noqa: E402
from bench.pink_peer import run_pink, run_pink_omni  # noqa: E402
from bench.planner_step import start_configuration  # noqa: E402
from bench.run import main  # noqa: E402
from kinematics.cell_model import CellModel  # noqa: E402

TIMING = {"p50", "p99", "mean"}


@pytest.mark.slow
def test_bench_json_structure_and_merge(tmp_path, capsys):
    out = tmp_path / "bench" / "bench.json"
    out.parent.mkdir()
    out.write_text(json.dumps({"latency_ms": {"kept": True}, "machine": "stale"}))
    assert main(["--out", str(out), "--cells", "ur5_trio", "--frames", "20", "--rounds", "3"]) == 0
    printed = capsys.readouterr().out
    assert "ur5_trio A [3/3]:" in printed and "ur5_trio C [1/3]:" in printed and "ours/pink" in printed

    data = json.loads(out.read_text())
    assert data["latency_ms"] == {"kept": True}
    machine = data["machine"]
    assert {"cpu_model", "cores", "python", "versions", "date", "shared"} <= set(machine)
    assert machine["shared"] is True
    assert {"numpy", "pinocchio", "pink"} <= set(machine["versions"])

    cell = data["planner_step_ms"]["ur5_trio"]
    assert set(cell) == {"A", "B", "C", "D"}
    assert {"m_mean", "m_min", "jerk_p99"} <= set(cell["D"]) and "on_pink_manipulability_frames" in cell["D"]
    for r in cell.values():
        assert TIMING | {"frames", "iterations_mean", "pos_err_mm_mean"} <= set(r)
        assert r["frames"] == 20
        assert 0 < r["p50"] <= r["p99"]
        assert len(r["p50_rounds"]) == 3 and r["p50"] == sorted(r["p50_rounds"])[1]  # the median round's
        assert r["iterations_mean"] >= 0 and r["pos_err_mm_mean"] >= 0

    pink = data["pink"]["ur5_trio"]
    assert TIMING | {"pos_err_mm", "mode"} <= set(pink)
    assert set(pink["pos_err_mm"]) == {"mean", "max"}
    assert pink["mode"] == "one_solve" and {"matched_iterations", "manipulability"} <= set(pink["modes"])
    assert {"m_mean", "jerk_p99"} <= set(pink["modes"]["manipulability"])
    assert pink["p50"] == sorted(pink["p50_rounds"])[1]
    assert data["config"]["rounds"] == 3

    assert set(data["ratio_ours_over_pink"]["ur5_trio"]) == {"A", "C", "D"}
    assert set(data["ratio_d"]["ur5_trio"]) == {"D_over_B_p50", "D_over_pink_manipulability_p50"}
    assert data["ratio_ours_over_pink"]["ur5_trio"]["A"] == pytest.approx(cell["A"]["p50"] / pink["p50"])
    assert data["paper_frame_ms"] == pytest.approx(3.58)
    assert data["targets"] == {
        "ur5_trio_C_p50_ms": 0.25,
        "ur5_trio_C_p99_ms": 1.0,
        "yumi_pair_C_p50_ms": 0.5,
        "ratio_max": 1.0,
        "D_over_B_p50_max": 2.0,
        "D_over_pink_manipulability_p50_max": 1.0,
    }
    meets = data["meets_targets"]
    assert set(meets) == set(data["targets"])
    assert isinstance(meets["ur5_trio_C_p50_ms"], bool) and meets["yumi_pair_C_p50_ms"] is None

    mobile = data["mobile_step_ms"]
    for traj in ("circle", "carry"):
        peer = mobile["pink_omni"][traj]
        assert TIMING | {"m_mean", "m_arm_mean", "jerk_p99", "wheel_speed_max_rad_s"} <= set(peer)
        assert peer["frames"] == 20 and peer["failures"] == 0 and peer["p50"] == sorted(peer["round_p50"])[1]
        ours = mobile["ms"][traj]["ur5_trio_omni"]
        for sc, ratio in mobile["ours_over_pink_omni_p50"][traj].items():
            assert ratio == pytest.approx(ours[sc]["p50"] / peer["p50"])

    contact = data["arm_contact_us"]
    assert set(contact["cells"]) == {"ur5_trio", "yumi_pair", "ur5_ring8"} and contact["config"]["frames"] == 20
    for r in contact["cells"].values():
        assert {"consumer_p50_us", "consumer_contract_p50_us", "planner_p50_us"} <= set(r) and len(r["rounds"]) == 3
        assert 0 < r["pairs_per_arm_max"] < r["pairs"] and r["consumer_p50_us"] > 0
    for name, r in contact["cells"].items():  # an arm against its own links: 5 pairs an arm on a UR5, no YuMi table
        assert r["self_pairs"] == (0 if name == "yumi_pair" else 5 * r["arms"]), (name, r["self_pairs"])
        assert (r["self_planner_p50_us"] is None) == (name == "yumi_pair")
        assert r["consumer_contract_without_self_p50_us"] > 0
    # 28 arm pairs x 14 x 14 arm capsules, and each of the 8 arms against the 7 other bases' 3 capsules
    assert contact["cells"]["ur5_ring8"]["pairs"] == 28 * 14 * 14 + 8 * 7 * 14 * 3


# ur5_trio: every frame sub-millimetre. yumi_pair: pink drives a yumi_a_right joint onto its limit (our
# solver keeps it at its 0.05 rad barrier margin), and the frame on which pink lets go of it overshoots by
# ~4 mm; every other frame stays sub-millimetre.
@pytest.mark.parametrize("cell_name, max_mm, frames_over_1mm", [("ur5_trio", 1.0, 0.0), ("yumi_pair", 10.0, 0.01)])
def test_pink_peer_tracks_targets(cell_name, max_mm, frames_over_1mm):
    # The approach to (0.2, 0, 0) passes the circle trajectory's peak speed, and the full pose is reachable
    # there for both cells, so a peer that lags or drifts shows up as error here.
    cell = CellModel.load(cell_name)
    poses = payload_poses(cell, "circle", frames=360)
    r = run_pink(cell, start_configuration(cell), poses, solves=1, mode="one_solve")
    assert r["failures"] == 0
    assert r["pos_err_mm"]["mean"] < 0.5
    assert r["pos_err_mm"]["max"] < max_mm
    assert r["frames_over_1mm"] <= frames_over_1mm
    assert r["rot_err_deg"]["mean"] < 0.1
    assert np.isfinite([r["p50"], r["p99"]]).all()


def test_pink_omni_peer_tracks_targets():
    # circle on the omni cell: its bases move with the payload (measured: up to 0.08 of their velocity bounds),
    # every wheel rolling by its OmniwheelTask; scenario A's task, so about our A's error (the rest pose's pull)
    cell = CellModel.load("ur5_trio_omni")
    r = run_pink_omni(cell, payload_poses(cell, "circle", frames=360))
    assert r["failures"] == 0
    assert r["pos_err_mm"]["mean"] < 0.5 and r["pos_err_mm"]["max"] < 1.0
    assert r["rolling_residual_max_m_s"] < 1e-9
    assert r["base_velocity_use_max"] <= 1.0 + 1e-9
    assert r["m_mean"] > r["m_arm_mean"] > 0
    assert np.isfinite([r["p50"], r["p99"], r["jerk_p99"]]).all()


def test_an_hour_extrapolated_from_two_lengths_never_takes_less_than_the_longer_log():
    from bench.report_scale import _extrapolate

    assert _extrapolate(12.0, 12.0, 0.5, 0.96) == pytest.approx(0.5 + 60 * 0.96)  # the line through the two
    # a slower shorter log (the load changed between them): the line falls, and once said the hour met its target
    assert _extrapolate(12.0, 12.0, 30.0, -1.5) == pytest.approx(60.0)
    assert _extrapolate(50.0, 12.0, -40.0, 1.0) == 50.0
