import json
import re
from pathlib import Path

import pytest

from analysis import claims, paper_values, report
from analysis.reproduce import Job, default_plan, default_regularizations
from analysis.reproduce import main as reproduce_main
from kinematics.trajectory import TRAJECTORY_DIR
from services.planner.replay import replay
from services.runtime.mcap_log import LogWriter, read_log

RUN_KEYS = {
    "log",
    "cell",
    "trajectory",
    "scenario",
    "regularization",
    "frames",
    "arms",
    "pos_err_mm",
    "vel",
    "acc",
    "jerk",
    "manipulability",
    "frame_time_ms",
}
FRAMES = 216  # 1.5 s at 144 Hz: the start of the circle's approach, where the payload begins to move


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Three scenarios and two ablation runs of a real cut of the bundled circle, replayed through the planner."""
    root = tmp_path_factory.mktemp("report")
    lines = (TRAJECTORY_DIR / "circle.csv").read_text().splitlines()
    # Faster than the file so 1.5 s hold real motion: every 4th sample, restamped at 144 Hz.
    rows = [lines[0]] + [f"{k / 144:.12f}," + row.split(",", 1)[1] for k, row in enumerate(lines[1::4][:FRAMES])]
    csv = root / "circle.csv"  # named like the bundled one so the report pairs it with Table I
    csv.write_text("\n".join(rows) + "\n")
    out, summaries = [], {}
    for scenario, reg, theta_m in [
        ("A", None, None),
        ("B", None, None),
        ("C", None, None),
        ("C", "previous", None),
        ("C", None, 0.0),
    ]:
        path = root / "logs" / f"ur5_trio_circle_{scenario}_{reg or 'default'}_{theta_m}.mcap"
        summaries[path.name] = replay(csv, "ur5_trio", scenario, path, reg, progress=False, theta_m=theta_m)
        out.append(path)
    return root, out, summaries


@pytest.fixture(scope="module")
def reported(logs):
    root, paths, _ = logs
    outdir = root / "out"
    rc = report.main(
        [str(p) for p in paths]
        + ["--md", str(outdir / "report.md"), "--json", str(outdir / "report.json"), "--plots", str(outdir / "plots")]
    )
    assert rc == 0
    return outdir, json.loads((outdir / "report.json").read_text()), (outdir / "report.md").read_text()


def test_json_has_one_run_per_log_with_the_documented_structure(logs, reported):
    _, paths, summaries = logs
    _, data, _ = reported
    assert [r["log"] for r in data["runs"]] == [str(p) for p in paths]
    for run, path in zip(data["runs"], paths):
        assert set(run) >= RUN_KEYS
        assert (run["cell"], run["trajectory"], run["frames"]) == ("ur5_trio", "circle", FRAMES)
        assert run["arms"] == ["ur5_0", "ur5_1", "ur5_2"]
        for key in ("pos_err_mm", "vel", "acc", "jerk"):
            assert {"mean", "std"} <= set(run[key]) and run[key]["mean"] >= 0 and run[key]["std"] >= 0
        assert {"mean", "std", "min"} <= set(run["manipulability"])
        assert {"mean", "p50", "p99"} <= set(run["frame_time_ms"])
        assert 0 < run["manipulability"]["min"] <= run["manipulability"]["mean"] < 0.2
        assert 0 < run["frame_time_ms"]["p50"] <= run["frame_time_ms"]["p99"]
        # the planner tracks a slow start of the circle to well under a millimetre
        assert run["pos_err_mm"]["mean"] < 1.0
        assert 0 < run["vel"]["mean"] < 5.0
        # m recomputed from the commanded q is the m the planner logged
        assert run["manipulability"]["mean"] == pytest.approx(
            summaries[Path(path).name]["mean_manipulability"], rel=1e-9
        )
        assert run["checks"]["max_abs_m_vs_logged"] < 1e-12
        assert run["checks"]["median_command_dt_s"] == pytest.approx(1 / 144, rel=1e-6)
    variants = [(r["scenario"], r["formulation"]) for r in data["runs"]]
    assert variants == [("A", "rest"), ("B", "rest"), ("C", "rest"), ("C", "previous"), ("C", "rest, theta_m=0")]
    main_claims = [c for c in data["claims"] if c["main"]]
    assert len(main_claims) == 1 and main_claims[0]["formulation"] == "rest"
    # a formulation without its A and B runs cannot be checked, and says so
    override = next(c for c in data["claims"] if c["formulation"] == "rest, theta_m=0")
    assert override["m_C>B>A"]["passed"] is None and "n/a" in override["m_C>B>A"]["text"]
    assert main_claims[0]["m_C>B>A"]["passed"] in (True, False)


def test_markdown_has_the_papers_layout_claims_ablation_and_linked_plots(reported):
    outdir, _, md = reported
    assert "## Method" in md and "backward" in md.lower()
    assert "### circle trajectory (paper Table I)" in md
    header = "|  | Pos. [mm] | Vel. [rad/s] | Acc. [rad/s^2] | Jerk [10^-3 rad/s^3] | m(q) |"
    assert header in md
    for sc, paper_pos in [("A", "0.32 ± 0.64"), ("B", "0.025 ± 0.015"), ("C", "0.022 ± 0.013")]:
        row = next(line for line in md.splitlines() if line.startswith(f"| UR5 Scenario {sc} |"))
        assert f"(paper {paper_pos})" in row
        assert re.search(r"\| [0-9.e+-]+ ± [0-9.e+-]+ \(paper", row)
    assert "## Claims check" in md and "mean m: C > B > A" in md
    assert ("✓" in md) or ("✗" in md)
    assert "## Ablation: regularization formulation" in md and "`previous`" in md
    assert "`rest, theta_m=0`" in md and "repeats the key" not in md
    assert "## Frame times" in md
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    # scenario A for the default formulation (Fig. 4), and B vs C (Fig. 5) where both ran
    assert len(links) == 2
    for link in links:
        png = outdir / link
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (outdir / "plots").iterdir()) == sorted(Path(link).name for link in links)


def test_progress_is_a_line_per_log_when_not_on_a_terminal(logs, tmp_path, capsys):
    _, paths, _ = logs
    assert report.main([str(paths[0]), "--json", str(tmp_path / "r.json")]) == 0
    err = capsys.readouterr().err
    assert f"[1/1] {paths[0]}: {FRAMES} frames" in err


@pytest.mark.parametrize("case", ["missing", "not_mcap", "no_output", "unknown_option"])
def test_bad_input_is_one_line_and_exit_2(logs, tmp_path, capsys, case):
    _, paths, _ = logs
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a log")
    argv = {
        "missing": [str(tmp_path / "nope.mcap"), "--md", str(tmp_path / "r.md")],
        "not_mcap": [str(junk), "--md", str(tmp_path / "r.md")],
        "no_output": [str(paths[0])],
        "unknown_option": [str(paths[0]), "--md", str(tmp_path / "r.md"), "--colour"],
    }[case]
    rc = _exit_code(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("teleop-report: error:")
    if case in ("missing", "not_mcap"):
        assert str(argv[0]) in err and not (tmp_path / "r.md").exists()


def test_a_cut_log_is_measured_up_to_the_cut_with_a_note(logs, tmp_path, capsys):
    _, paths, _ = logs
    cut = tmp_path / "cut.mcap"
    data = paths[0].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # a file cut anywhere (copied half): no footer or summary
    assert report.main([str(cut), "--json", str(tmp_path / "r.json"), "--no-progress"]) == 0
    run = json.loads((tmp_path / "r.json").read_text())["runs"][0]
    assert 0 < run["frames"] < FRAMES
    assert any("cut short" in n for n in run["notes"])
    assert f"warning: {cut}: log is cut short" in capsys.readouterr().err


def _exit_code(argv) -> int:
    """main()'s return value, or the code argparse exits with."""
    try:
        return report.main(argv)
    except SystemExit as e:
        return e.code


# --- the paper's tables and the claims logic ------------------------------------------------------------


def test_paper_tables_are_complete_and_spot_checked():
    for traj in paper_values.TRAJECTORIES:
        for cell in paper_values.CELLS:
            for sc in paper_values.SCENARIOS:
                row = paper_values.paper_row(cell, traj, sc)
                assert set(row) == set(paper_values.METRICS)
    pv = paper_values.paper_value
    assert (pv("ur5_trio", "circle", "A", "vel").mean, pv("ur5_trio", "circle", "A", "vel").std) == (0.12, 0.93)
    assert pv("yumi_pair", "square", "A", "pos_err_mm").text == "52.5 ± 108.7"
    assert pv("ur5_trio", "teleop", "C", "jerk").text == "3.1 ± 30"
    assert pv("yumi_pair", "teleop", "A", "manipulability").text == "0.020 ± 0.010"
    assert pv("ur5_trio", "square", "C", "acc").mean == 0.0055
    assert pv("ur5_trio", "circle_cut", "A", "vel") is None


def test_claims_need_strict_inequalities_and_every_scenario():
    assert claims.rank_claim({"A": 0.04, "B": 0.07, "C": 0.074}).passed is True
    tie = claims.rank_claim({"A": 0.04, "B": 0.07, "C": 0.07})
    assert tie.passed is False and "C 0.07 = B 0.07" in tie.text
    close = claims.rank_claim({"A": 0.04, "B": 0.07, "C": 0.07 - 1e-9})
    assert close.passed is False and "C - B = -1e-09" in close.text
    assert claims.rank_claim({"A": 0.04, "B": 0.07, "C": None}).passed is None
    assert claims.below_a_claim({"A": 1.0, "B": 0.5}, "B").passed is True
    assert claims.below_a_claim({"A": 1.0, "C": 2.0}, "C").passed is False
    assert all(c.passed for c in claims.check_paper("yumi_pair", "teleop").values())


def test_reproduce_puts_the_cells_default_first_and_names_logs_by_run():
    assert default_regularizations(["ur5_trio", "yumi_pair"]) == ["rest", "previous", "anchor"]
    assert Job("yumi_pair", "teleop", "C", "previous").name == "yumi_pair_teleop_C_previous"
    assert Job("ur5_trio", "circle", "C", "anchor", 0.0).name == "ur5_trio_circle_C_anchor_theta0"


def test_default_plan_runs_c_only_where_a_and_b_are_identical_by_construction():
    full = default_plan(["rest", "previous", "anchor"])
    paper = default_plan(["rest", "previous", "anchor"], extensions=False)
    assert full[: len(paper)] == paper  # the paper's runs first, as they were
    plan = {(f.regularization, f.theta_m): f for f in paper}
    assert plan[("rest", None)].scenarios == ("A", "B", "C")
    assert plan[("previous", None)].scenarios == ("A", "B", "C")
    assert plan[("anchor", None)].scenarios == ("C",) and plan[("anchor", None)].ab_from == "rest"
    assert plan[("previous", 0.0)].ab_from == "previous" and plan[("anchor", 0.0)].ab_from == "rest"
    assert ("rest", 0.0) not in plan  # Newton undoes the step with rest: theta_m cannot matter
    # beyond the paper: D and pink with the default formulation, and A-D again with the limiter
    extra = full[len(paper) :]
    assert [(f.scenarios, f.limited) for f in extra] == [(("D", "pink"), False), (("A", "B", "C", "D"), True)]
    assert Job("ur5_trio", "circle", "D", "rest", None, True).name == "ur5_trio_circle_D_rest_limited"
    with pytest.raises(SystemExit) as exc:
        reproduce_main(["--out", "x", "--regularizations", "rest,wrong"])
    assert exc.value.code == 2


def _split_as_restarts(src: Path, first: Path) -> None:
    """``src`` rewritten as a run whose recorder restarted halfway (two segments, the first cut without its
    footer as a killed recorder leaves it) and whose planner restarted at the same point (its steps and every
    stream's seq from 0 again, as a new planner process numbers them)."""
    from services.runtime.mcap_log import LogWriter, read_log
    from services.runtime.segments import RUN_ID_KEY, SEGMENT_KEY, segment_path

    data = read_log(src)
    messages = list(data.messages())
    half = len(messages) // 2
    split_step = next(m.msg.step for m in messages[half:] if m.topic_name == "planner_diagnostics")
    meta = {**data.run_meta, RUN_ID_KEY: "run-1"}
    for n, part in ((1, messages[:half]), (2, messages[half:])):
        seq: dict[str, int] = {}
        path = segment_path(first, n)
        with LogWriter(path, data.cell_meta, {**meta, SEGMENT_KEY: str(n)}, data.urdf_texts) as log:
            for m in part:
                msg = m.msg
                if n == 2 and m.topic_name in ("command", "handle_target", "planner_diagnostics"):
                    s = seq[m.key] = seq.get(m.key, -1) + 1
                    msg = msg.model_copy(update={"header": msg.header.model_copy(update={"seq": s})})
                    msg = msg.model_copy(update={"step": max(0, msg.step - split_step + 1)})
                log.write(m.key, msg, m.log_time_ns)
        if n == 1:
            raw = path.read_bytes()
            path.write_bytes(raw[: len(raw) - 64])  # no footer: the recorder was killed


def test_a_runs_segments_are_read_as_one_run(logs, tmp_path):
    """A recorder restarted during a run wrote <run>_seg02.mcap beside <run>.mcap; a planner restarted numbers
    its steps from 0 again. The report given the first segment measures the whole run, the same as it was."""
    _, paths, _ = logs
    whole = paths[2]  # scenario C
    first = tmp_path / "run" / "ur5_trio_circle_C.mcap"
    first.parent.mkdir()
    _split_as_restarts(whole, first)
    assert sorted(p.name for p in first.parent.iterdir()) == ["ur5_trio_circle_C.mcap", "ur5_trio_circle_C_seg02.mcap"]
    for given in ([first], [first, first.with_name("ur5_trio_circle_C_seg02.mcap")]):
        assert report.main([*map(str, given), "--json", str(tmp_path / "r.json"), "--no-progress", "--force"]) == 0
        (run,) = json.loads((tmp_path / "r.json").read_text())["runs"]
        assert report.main([str(whole), "--json", str(tmp_path / "w.json"), "--no-progress", "--force"]) == 0
        (want,) = json.loads((tmp_path / "w.json").read_text())["runs"]
        assert run["frames"] == want["frames"] == FRAMES
        for key in ("pos_err_mm", "vel", "acc", "jerk", "manipulability"):
            assert run[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), key
        notes = " ".join(run["notes"])
        assert "2 segments" in notes and "planner started 2 times" in notes and "segment 1 of 2" in notes


# --- one-line refusals and nothing silent ---------------------------------------------------------------


def test_existing_outputs_are_kept_without_force(logs, tmp_path, capsys):
    _, paths, _ = logs
    for option, name in (("--md", "r.md"), ("--json", "r.json")):
        out = tmp_path / name
        out.write_text("precious")
        rc = _exit_code([str(paths[0]), option, str(out), "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.splitlines() == [err] and "exists" in err and "--force" in err
        assert out.read_text() == "precious"
        assert report.main([str(paths[0]), option, str(out), "--no-progress", "--force"]) == 0
        assert out.read_text() != "precious"
        capsys.readouterr()
    plots = tmp_path / "plots"
    assert report.main([str(paths[0]), "--plots", str(plots), "--no-progress"]) == 0
    capsys.readouterr()
    (png,) = plots.iterdir()
    before = png.read_bytes()
    assert report.main([str(paths[0]), "--plots", str(plots), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and err.startswith("teleop-report: error: --plots") and "--force" in err
    assert png.read_bytes() == before


@pytest.mark.parametrize("index, name", [(0, "A_err_m_"), (1, "m_B_"), (2, "m_C_")])
def test_plots_of_a_single_log_are_written(logs, tmp_path, index, name):
    _, paths, _ = logs
    assert (
        report.main([str(paths[index]), "--plots", str(tmp_path), "--md", str(tmp_path / "r.md"), "--no-progress"]) == 0
    )
    (png,) = tmp_path.glob("*.png")
    assert png.name.startswith(name) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.name in (tmp_path / "r.md").read_text()


def test_a_lone_d_log_gets_its_own_figure(logs, tmp_path):
    """`make reproduce --scenarios D` (no B or C run to draw D beside) used to stop at the plots with an error."""
    root, _, _ = logs
    log = tmp_path / "ur5_trio_circle_D.mcap"
    replay(root / "circle.csv", "ur5_trio", "D", log, None, progress=False)
    plots = tmp_path / "plots"
    assert report.main([str(log), "--plots", str(plots), "--md", str(tmp_path / "r.md"), "--no-progress"]) == 0
    (png,) = plots.glob("*.png")
    assert png.name.startswith("m_D_") and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.name in (tmp_path / "r.md").read_text() and "scenario D" in (tmp_path / "r.md").read_text()


def test_a_live_logs_derivatives_are_flagged_as_not_comparable_with_the_papers(logs, tmp_path):
    _, paths, _ = logs
    offline = read_log(paths[2])
    live = tmp_path / "live.mcap"
    with LogWriter(live, offline.cell_meta, offline.run_meta | {"source": "live"}, offline.urdf_texts) as w:
        for m in offline.messages():
            w.write(m.key, m.msg, m.log_time_ns)
    assert (
        report.main([str(live), "--md", str(tmp_path / "live.md"), "--json", str(tmp_path / "l.json"), "--no-progress"])
        == 0
    )
    md = (tmp_path / "live.md").read_text()
    assert "| UR5 Scenario C (live log) |" in md
    assert "not comparable with the paper's" in md
    (run,) = json.loads((tmp_path / "l.json").read_text())["runs"]
    assert any("not comparable with the paper's" in n for n in run["notes"])
    assert report.main([str(paths[2]), "--md", str(tmp_path / "offline.md"), "--no-progress"]) == 0
    assert "not comparable" not in (tmp_path / "offline.md").read_text()


def test_d_targets_and_the_ranking_are_checked_per_pair(tmp_path):
    """D beside B, C and a limited D on a cut of the circle: the report's JSON carries D's targets, the
    limiter's table and the D > C > B > A ranking, each with what passed."""
    lines = (TRAJECTORY_DIR / "circle.csv").read_text().splitlines()
    csv = tmp_path / "circle.csv"
    csv.write_text("\n".join(lines[: FRAMES + 1]) + "\n")
    paths = []
    for scenario, limited in (("A", False), ("B", False), ("C", False), ("D", False), ("B", True), ("D", True)):
        path = tmp_path / "logs" / f"{scenario}_{limited}.mcap"
        replay(csv, "ur5_trio", scenario, path, progress=False, limit_commands=limited)
        paths.append(path)
    out = tmp_path / "out"
    assert report.main([str(p) for p in paths] + ["--md", str(out / "r.md"), "--json", str(out / "r.json")]) == 0
    data = json.loads((out / "r.json").read_text())
    rows = {(r["formulation"]): r for r in data["d_targets"]}
    assert set(rows) == {"rest", "rest, limited"}
    main = rows["rest"]
    assert set(main["passed"]) >= {"m_D>=best_C", "m_D>=factor*B", "min_m_D>=B", "pos_err_D<=B+0.01mm", "jerk_p99_D<=B"}
    assert main["passed"]["within_limits_D_limited"] is True
    assert main["m_factor_target"] == 1.05
    lim = {(r["scenario"]) for r in data["limiter"]}
    assert lim == {"B", "D"}
    ranking = next(c for c in data["claims"] if c["formulation"] == "rest")["m_D>C>B>A"]
    assert ranking["passed"] is False and "✗" in ranking["text"]  # C = B under rest: the ranking fails there
    md = (out / "r.md").read_text()
    assert "## Scenario D: targets" in md and "## The acceleration- and jerk-limiter, per scenario" in md
    assert "D > C > B > A" in md


def test_ranking_claim_marks_each_failing_pair():
    c = claims.ranking_claim({"D": 0.08, "C": 0.07, "B": 0.07, "A": 0.06})
    assert c.passed is False and c.text.startswith("✗ D 0.08 >") and "= ✗ B" in c.text
    assert claims.ranking_claim({"D": 0.08, "C": 0.075, "B": 0.07, "A": 0.06}).passed is True
    assert claims.ranking_claim({"C": 0.07, "B": 0.06}).passed is None
