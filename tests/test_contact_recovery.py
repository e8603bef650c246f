"""The contact stops let go (analysis/contact_recovery.py): after the upside-down attack, home targets bring the
live planner's commands (its service without a bus: core, limiter, guard, both contact checks) back onto the
solution. The cases are the offline sweep's that stayed held on main before the steered steps went on at their
pace (3 of its 168 runs; the live test failed once in ~17): the self-contact stop held ur5_2 turned and flipped
(520-635 steers, 3.93 rad off after 60 s; the live failure: 658 steers, 3.37 rad)."""

from __future__ import annotations

import pytest

from analysis.contact_recovery import main, run
from kinematics.cell_model import CellModel


@pytest.mark.parametrize(("rate_hz", "extra_s", "seed"), [(144.0, 2.9, 0), (60.0, 2.0, 1)])
def test_after_the_upside_down_attack_home_targets_bring_the_arms_back(rate_hz, extra_s, seed):
    r = run(CellModel.load("ur5_trio"), rate_hz, extra_s, seed, limit_s=30.0)
    assert r.contact_holds > 0  # the attack did stop the arms
    assert r.back_s is not None and r.lag_rad == 0.0, r
    assert r.contact_holds + r.self_contact_holds < 300, r


def test_the_sweep_prints_a_line_a_run_and_a_summary_and_refuses_bad_options(capsys):
    assert main(["--rates", "144", "--seeds", "1", "--extra", "0.3", "0.3", "0.1", "--limit", "30"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and '"back_s"' in lines[0] and '"stuck": 0' in lines[1]
    with pytest.raises(SystemExit):
        main(["--seeds", "0"])
