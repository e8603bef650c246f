"""The latency bench: how it counts (lost vs skipped by the latest-wins planner, the clutch's grabbed packets), and
a very short live run through ``bench.run`` that writes the documented ``latency_ms`` layout beside the other keys.

Structure only: timing is never pass/fail here, the machine is shared.
"""

import json
import os
import time

import numpy as np
import pytest

from bench.latency import _meets, grabbed_mask, phase_figures, rate_label
from bench.latency_cpu import Counters, pooled, read_counters
from bench.latency_cpu import phase_figures as cpu_phase_figures
from bench.latency_floor import floor_figures
from bench.latency_stages import stage_figures, stage_samples
from bench.latency_stats import PhaseSamples, auth_cost, figures, hop_figures, phase_samples
from bench.run import main

STATS = {"p50", "p99"}


def test_the_clutch_replay_holds_from_above_0_6_until_below_0_4():
    grips = [0.0, 0.5, 0.61, 0.5, 0.41, 0.39, 0.5, 0.7]
    assert grabbed_mask(grips).tolist() == [False, False, True, True, True, False, False, True]


def test_rate_labels_are_the_json_keys():
    assert rate_label(144.0) == "144hz" and rate_label(1000.0) == "1khz"


def _packets(n: int, grab_from: int, grab_to: int, t0: int = 1_000_000_000):
    """n packets 1 ms apart, grip squeezed on [grab_from, grab_to)."""
    return [(i, t0 + i * 1_000_000, 1.0 if grab_from <= i < grab_to else 0.0) for i in range(n)]


def test_skipped_targets_are_not_lost_and_a_gap_in_the_recorder_is():
    packets = _packets(20, 5, 15)  # 10 grabbed packets -> payload targets seq 100..109
    origin = {100 + k: packets[5 + k][1] for k in range(10)}
    recorded = {s: (o, o + 2_000_000) for s, o in origin.items() if s != 104}  # the recorder missed one
    # the planner followed every other target (latest wins), the last one included
    commands = {s: o + 3_000_000 for s, o in origin.items() if s % 2 == 1}
    to_cmd, to_rec, counts = phase_figures(packets, origin, recorded, commands)
    assert to_cmd["samples"] == 5 and to_cmd["skipped_by_planner"] == 5 and to_cmd["lost"] == 0
    assert to_cmd["p50"] == pytest.approx(3.0) and to_cmd["p99"] == pytest.approx(3.0)
    assert to_rec["samples"] == 9 and to_rec["lost"] == 1 and to_rec["p50"] == pytest.approx(2.0)
    assert counts == {
        "sent": 20,
        "sent_grabbed": 10,
        "targets_published": 10,
        "targets_superseded": 0,
        "targets_recorded": 9,
        "targets_commanded": 5,
    }


def test_targets_the_bridge_superseded_are_not_lost_but_a_controller_state_the_recorder_missed_is():
    packets = _packets(20, 5, 15)  # 10 grabbed; the bridge published 4 targets and superseded 6 (latest wins)
    origin = {k: packets[5 + 2 * k + 1][1] for k in range(4)}
    recorded = {s: (o, o + 1_000_000) for s, o in origin.items()}
    commands = {s: o + 2_000_000 for s, o in origin.items()}
    controllers = {ns for _, ns, _ in packets[:-1]}  # the recorder has every controller state but the last
    ps = phase_samples(packets, origin, recorded, commands, superseded=6, controllers_recorded=controllers, accepted=20)
    assert ps.command_lost == 0 and ps.superseded_by_bridge == 6
    assert ps.recorder_lost == 1 and ps.counts["controllers_recorded"] == 19
    to_cmd, to_rec, counts = figures([ps])
    assert to_cmd["superseded_by_bridge"] == 6 and to_cmd["lost"] == 0 and to_rec["lost"] == 1
    assert counts["targets_superseded"] == 6 and counts["targets_published"] == 4
    # without the bridge's count those 6 would be grabbed packets without a target: lost
    assert phase_samples(packets, origin, recorded, commands).command_lost == 6


def test_the_floor_is_the_three_hops_p50_plus_the_paced_step():
    chain = (np.array([0.4e6, 0.5e6, 0.6e6]), 1)
    fig = floor_figures([chain], [np.array([300.0, 400.0, 500.0])])
    assert fig["three_hops"]["p50"] == pytest.approx(0.5) and fig["three_hops"]["lost"] == 1
    assert fig["paced_step"]["p50"] == pytest.approx(0.4) and fig["p50"] == pytest.approx(0.9)
    assert floor_figures([], [])["p50"] is None


def test_a_target_no_command_followed_and_a_packet_without_target_are_lost():
    packets = _packets(12, 2, 10)  # 8 grabbed
    # the bridge published targets for 7 of them (seq 0..6); nobody saw one for the last grabbed packet
    origin = {k: packets[2 + k][1] for k in range(7)}
    recorded = {s: (o, o + 1_000_000) for s, o in origin.items()}
    commands = {s: o + 1_000_000 for s, o in origin.items() if s <= 4}  # 5 and 6: never followed
    to_cmd, to_rec, counts = phase_figures(packets, origin, recorded, commands)
    assert to_cmd["lost"] == 1 + 2 and to_cmd["skipped_by_planner"] == 0
    assert to_rec["lost"] == 0 and counts["targets_published"] == 7
    # another phase's targets in the same maps are not this phase's business
    other = {50: 5, 51: 6}
    to_cmd2, to_rec2, counts2 = phase_figures(packets, {**origin, **other}, recorded, commands)
    assert (to_cmd2, to_rec2, counts2) == (to_cmd, to_rec, counts)


@pytest.mark.slow
def test_bench_run_with_latency_writes_the_latency_key_and_keeps_the_others(tmp_path, capsys):
    out = tmp_path / "bench.json"
    out.write_text(json.dumps({"someone_elses": {"kept": True}}))
    assert (
        main(
            [
                "--out",
                str(out),
                "--cells",
                "ur5_trio",
                "--scenarios",
                "C",
                "--frames",
                "5",
                "--latency",
                "--latency-seconds",
                "0.5",
                "--latency-rounds",
                "1",
                "--latency-bus-auth",
                "none",
                "usrpwd",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "packet_to_command" in printed and "zenoh_hop" in printed

    data = json.loads(out.read_text())
    assert data["someone_elses"] == {"kept": True} and "planner_step_ms" in data
    lat = data["latency_ms"]
    assert {"packet_to_command", "packet_to_recorder", "zenoh_hop"} <= set(lat)
    for path in ("packet_to_command", "packet_to_recorder"):
        assert set(lat[path]) == {"144hz", "1khz"}
        for label, r in lat[path].items():
            assert STATS | {"lost"} <= set(r), (path, label)
            assert isinstance(r["lost"], int) and r["lost"] >= 0
            assert r["samples"] > 0 and 0 <= r["p50"] <= r["p99"]
    for r in lat["packet_to_command"].values():
        assert isinstance(r["skipped_by_planner"], int) and r["skipped_by_planner"] >= 0
    for label, pk in lat["packets"].items():
        assert pk["sent"] > 0 and pk["sent_grabbed"] > 0 and pk["accepted"] is not None
        assert pk["targets_published"] >= lat["packet_to_recorder"][label]["samples"]
    hop = lat["zenoh_hop"]
    assert set(hop) >= STATS and hop["samples"] > 0 and 0 <= hop["p50"] <= hop["p99"]
    assert 250 <= hop["payload_bytes"] <= 350
    assert set(lat["meets_targets"]) == set(lat["targets"])
    floor = lat["floor"]
    assert floor["three_hops"]["samples"] > 0 and floor["paced_step"]["samples"] > 0
    assert floor["p50"] == pytest.approx(floor["three_hops"]["p50"] + floor["paced_step"]["p50"])
    assert 0 <= lat["recorder_lag"]["p50"] <= lat["recorder_lag"]["p99"] <= lat["recorder_lag"]["max"]
    (writer,) = lat["by_bus_auth"]["usrpwd"]["recorder_lag"]["writer_rounds"]  # one round: its writer's worst
    assert writer["batch_ms_max"] > 0 and writer["flush_ms_max"] > 0 and writer["flush_cpu_ms"] >= 0
    for label, pk in lat["packets"].items():  # every accepted sample's controller state was recorded, or counted lost
        assert pk["controllers_recorded"] + lat["packet_to_recorder"][label]["lost"] >= pk["accepted"]
    assert all(v is None or isinstance(v, bool) for v in lat["meets_targets"].values())
    assert np.isfinite([lat["packet_to_command"]["1khz"]["p50"], hop["p99"]]).all()
    # the top-level figures are make run's bus; the open bus's beside them, and the ratio of the two
    assert lat["bus_auth"] == "usrpwd" and set(lat["by_bus_auth"]) == {"none", "usrpwd"}
    assert lat["by_bus_auth"]["usrpwd"]["zenoh_hop"]["p50"] == hop["p50"]
    for bus in ("none", "usrpwd"):
        assert lat["by_bus_auth"][bus]["packet_to_command"]["144hz"]["samples"] > 0
        assert len(lat["by_bus_auth"][bus]["rounds"]) == 1
    cost = lat["auth_cost"]["usrpwd"]
    assert set(cost) == {"packet_to_command_144hz", "packet_to_command_1khz", "packet_to_recorder_144hz"} | {
        "packet_to_recorder_1khz",
        "zenoh_hop",
    }
    assert all(r is not None and r > 0 for r in cost.values())
    assert "zenoh_hop" in printed and " x" in printed  # the comparison's ratios in the table
    for label in ("144hz", "1khz"):  # where the time goes: every followed target split at its stamps
        st = lat["stages"][label]
        assert st["bridge"]["samples"] == st["to_command"]["samples"] > 0
        assert st["planner_step"]["p50"] > 0 and st["sum_of_p50"] is not None
    for label in ("144hz", "1khz"):  # every process's CPU per packet, the sender's and the bench's beside them
        cpu = lat["cpu_per_packet"][label]["median_of_rounds"]
        assert {"router", "recorder", "simulator", "planner", "input_bridge", "bench", "sender"} <= set(cpu)
        assert cpu["input_bridge"]["cpu_us"] > 0 and cpu["sender"]["wakeups"] > 0
        assert cpu["pipeline"]["cpu_us"] == pytest.approx(
            sum(cpu[n]["cpu_us"] for n in ("router", "recorder", "simulator", "planner", "input_bridge"))
        )


def test_the_stages_split_each_followed_target_at_its_messages_stamps():
    origin = {1: 0, 2: 10_000_000, 3: 20_000_000}
    target_stamp = {1: 400_000, 2: 10_500_000, 3: 20_400_000}
    command_stamp = {1: 1_400_000, 2: 11_300_000}  # 3: no command stamp: not timed
    frame_us = {1: 300.0, 2: 300.0, 3: 300.0}
    command_rx = {1: 2_000_000, 2: 12_100_000, 3: 21_000_000}
    target_rx = {1: 600_000}
    first_rx = {1: 1_700_000, 2: 11_600_000}
    st = stage_samples([1, 2, 3], origin, target_stamp, command_stamp, frame_us, command_rx, target_rx, first_rx)
    assert st["bridge"].tolist() == [400_000, 500_000]
    assert st["to_planner"].tolist() == [700_000, 500_000]
    assert st["planner_step"].tolist() == [300_000, 300_000]
    assert st["to_command"].tolist() == [600_000, 800_000]
    assert st["target_hop"].tolist() == [200_000]
    assert st["first_command"].tolist() == [300_000, 300_000]
    # each target's stages add up to its packet -> command time
    total = np.array([command_rx[s] - origin[s] for s in (1, 2)])
    assert np.array_equal(sum(st[k] for k in ("bridge", "to_planner", "planner_step", "to_command")), total)
    fig = stage_figures([st, st])
    assert fig["bridge"]["samples"] == 4 and fig["bridge"]["p50"] == pytest.approx(0.45)
    assert fig["sum_of_p50"] == pytest.approx(0.45 + 0.6 + 0.3 + 0.7)


def test_rounds_pool_their_samples_and_the_cost_is_a_ratio_of_medians():
    a = PhaseSamples(np.array([1e6, 3e6]), np.array([2e6]), 1, 2, 0, {"sent": 10, "accepted": 9})
    b = PhaseSamples(np.array([2e6]), np.array([4e6]), 0, 1, 1, {"sent": 5, "accepted": None})
    to_cmd, to_rec, counts = figures([a, b])
    assert to_cmd["p50"] == pytest.approx(2.0) and to_cmd["samples"] == 3
    assert (to_cmd["lost"], to_cmd["skipped_by_planner"], to_rec["lost"]) == (1, 3, 1)
    assert counts["sent"] == 15 and counts["accepted"] is None  # unknown in one round: unknown in all
    hop = hop_figures([(np.array([1e5, 3e5]), 0), (np.array([2e5]), 2)], 300, 1000.0)
    assert hop["p50"] == pytest.approx(0.2) and hop["lost"] == 2

    def bus(p50_cmd, p50_hop):
        return {
            "packet_to_command": {"144hz": {"p50": p50_cmd}},
            "packet_to_recorder": {"144hz": {"p50": None}},
            "zenoh_hop": {"p50": p50_hop},
        }

    cost = auth_cost({"none": bus(1.0, 0.2), "usrpwd": bus(1.5, 0.3)})
    assert cost == {
        "usrpwd": {
            "packet_to_command_144hz": pytest.approx(1.5),
            "packet_to_recorder_144hz": None,
            "zenoh_hop": pytest.approx(1.5),
        }
    }
    assert auth_cost({"usrpwd": bus(1.5, 0.3)}) == {}  # nothing to compare with


def test_the_targets_are_judged_on_one_run_and_unknown_when_not_measured():
    result = {
        "packet_to_command": {"144hz": {"p50": 2.0, "p99": 6.0}, "1khz": {"p99": 15.0}},
        "packet_to_recorder": {"1khz": {"p99": 40.0, "lost": 0}},
        "recorder_lag": {"p99": 60.0},
        "floor": {"p50": 1.5},
    }
    assert _meets(result) == {
        "packet_to_command_1khz_p99_ms": True,
        "packet_to_command_1khz_p99_over_144hz_p99": True,  # 15 / 6 = 2.5
        "recorder_lag_1khz_p99_ms": False,  # the recorder's own lag is over 50 ms
        "recorder_lost_1khz": True,
        "packet_to_command_144hz_p50_over_floor_ms": True,  # 2.0 - 1.5
        "packet_to_command_144hz_p99_ms": True,
    }
    result["packet_to_command"]["144hz"]["p99"] = 4.0  # 15 / 4 > 3
    assert _meets(result)["packet_to_command_1khz_p99_over_144hz_p99"] is False
    assert set(_meets({"packet_to_command": {}}).values()) == {None}


def test_cpu_counters_count_this_process_s_own_work_and_its_wake_ups():
    before = read_counters(os.getpid())
    t0 = time.process_time()
    while time.process_time() - t0 < 0.05:  # work on a CPU
        pass
    for _ in range(5):
        time.sleep(0.001)  # blocks and is woken: a voluntary switch each
    after = read_counters(os.getpid())
    assert before is not None and after is not None
    d = after - before
    assert d.cpu_ns >= 0.04e9 and d.wakeups >= 5 and d.wait_ns >= 0
    assert read_counters(2**22 + 12345) is None  # no such process


def test_cpu_per_packet_takes_the_idle_rate_off_and_the_pipeline_leaves_the_bench_out():
    idle = {"seconds": 1.0, "by_process": {"planner": Counters(1_000_000, 0, 100), "bench": Counters(0, 0, 0)}}
    phase = {
        "seconds": 2.0,
        "by_process": {"planner": Counters(12_000_000, 4_000_000, 1200), "bench": Counters(5_000_000, 0, 50)},
    }
    fig = cpu_phase_figures(phase, idle, packets=100)
    planner = fig["by_process"]["planner"]
    assert planner["cpu_us"] == pytest.approx(120.0) and planner["cpu_us_over_idle"] == pytest.approx(100.0)
    assert planner["wakeups"] == pytest.approx(12.0) and planner["wakeups_over_idle"] == pytest.approx(10.0)
    assert planner["wait_us"] == pytest.approx(40.0) and planner["cpu_share"] == pytest.approx(0.006)
    assert fig["pipeline"]["cpu_us"] == pytest.approx(120.0)  # the bench's own 50 us are beside it
    pooled_figs = pooled([fig, cpu_phase_figures(phase, None, packets=50)])
    assert pooled_figs["median_of_rounds"]["planner"]["cpu_us"] == pytest.approx(180.0)  # of 120 and 240
    assert pooled_figs["median_of_rounds"]["planner"]["cpu_us_over_idle"] == pytest.approx(100.0)  # one round has it


def test_the_kernel_warm_up_runs_the_planners_own_and_names_its_failure():
    from bench.latency import warm_kernels
    from services.launch import LaunchError

    warm_kernels("ur5_trio")  # the cache the rounds' planner loads from, filled or already there
    with pytest.raises(LaunchError, match="warm-up failed"):
        warm_kernels("no_such_cell")
