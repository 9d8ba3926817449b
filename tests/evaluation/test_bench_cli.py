"""`taskctl bench insertion`, `taskctl bench motion` and `taskctl bench detector` end to end through the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from taskctl.cli import main
from taskctl.evaluation import bench_capture, bench_insertion
from taskctl.evaluation.bench_realtime import PARTS
from tests.paths import CONFIGS


def test_bench_insertion_meets_the_clearance_contract(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a short sweep (the full one is docs/results/bench_insertion.json): one offset each side of
    # the 0.15 mm play and one far off, in four directions, the onset bisected to 5 um
    monkeypatch.setattr(bench_insertion, "OFFSETS_MM", (0.0, 0.14, 0.16, 1.0))
    monkeypatch.setattr(bench_insertion, "CLEARANCE_RESOLUTION_MM", 0.005)
    monkeypatch.setattr(bench_capture, "CAPTURE_OFFSETS_MM", ())  # its trials: tests/hw/test_insertion_physics.py
    out = tmp_path / "insertion.json"
    assert main(["bench", "insertion", "--json", str(out)]) == 0  # exit 1 when the contract fails
    res = json.loads(out.read_text())
    trials = res["trials"]
    assert sorted({(t["offset_mm"], t["direction_deg"]) for t in trials}) == [(0.0, 0.0)] + [
        (o, d) for o in (0.14, 0.16, 1.0) for d in (0.0, 90.0, 180.0, 270.0)]
    assert all(t["outcome"] == ("seated" if t["offset_mm"] <= 0.14 else "blocked") for t in trials)
    assert all(t["seated"] == (t["outcome"] == "seated") for t in trials)
    assert max(t["peak_penetration_mm"] for t in trials) <= 0.03
    assert all(set(t) >= {"offset_mm", "direction_deg", "outcome", "peak_force_z_n", "final_height_mm",
                          "peak_penetration_mm", "entry_offset_mm"} for t in trials)
    assert [c["direction_deg"] for c in res["clearance"]] == [0.0, 90.0, 180.0, 270.0]
    for c in res["clearance"]:  # the effective play is the geometric one (0.150-0.153 mm by direction)
        assert c["seats_at_mm"] < c["blocked_at_mm"] <= c["seats_at_mm"] + 0.005
        assert abs(c["effective_mm"] - c["geometric_mm"]) <= 0.01 and 0.15 <= c["geometric_mm"] <= 0.153
    assert res["contract"]["ok"] and res["physics"]["collision_margin"] > 0
    cap = res["capture"]  # the sharp cell's peg: a C0.5 chamfer swept as a candidate
    assert not cap["shipped"] and cap["peg_chamfer_mm"] == 0.5
    assert cap["trials"] == [] and set(cap["outcomes"]) == {"seated", "blocked", "jammed", "moving"}
    assert res["mesh"]["in_phase_seated"] and res["mesh"]["half_pitch_blocked"]
    assert res["mesh"]["rotary_search_meshed"]


def test_bench_motion_reports_the_contract_and_where_the_wall_time_goes(tmp_path: Path) -> None:
    out, md = tmp_path / "motion.json", tmp_path / "motion.md"
    # --config: the tick profile runs this config (the short one here; the assembly by default)
    assert main(["bench", "motion", "--n", "30", "--runs", "grasp_return", "--json", str(out),
                 "--markdown", str(md), "--config", "configs/bench_grasp_return.yaml"]) == 0
    res = json.loads(out.read_text())
    assert res["fk_max_error_m"] < 1e-6
    assert res["ik_success_rate"] == 1.0
    assert res["ik_median_ms"] > 0 and res["ruckig_median_ms"] > 0
    rt = res["realtime"]
    stream, demand = rt["runs"]
    assert (stream["name"], demand["name"]) == ("grasp_return, stream camera", "grasp_return, on demand")
    assert stream["camera"] == "stream 320x240 at 10 Hz" and demand["camera"].startswith("on demand")
    for r in (stream, demand):
        assert r["status"] == "SUCCESS" and r["physics_steps"] == round(r["sim_time_s"] / 0.001)
        split = r["wall_s_per_sim_s"]
        assert list(split) == list(PARTS) == list(r["wall_s"])
        # the parts account for the whole wall time: their sum is 1 / the real-time factor
        assert sum(split.values()) == pytest.approx(1 / r["realtime_factor"], rel=0.02)
        assert all(split[k] > 0 for k in ("physics", "force_reflex", "controller", "safety", "logging",
                                          "channel_sampler", "setup"))
        assert split["other"] > -1e-3 and split["inference"] == 0.0  # grasp + return runs no model
        assert r["realtime_factor_running"] > r["realtime_factor"]
        assert r["realtime_factor_cpu"] == pytest.approx(r["sim_time_s"] / r["cpu_time_s"], rel=1e-2)
        # the load beside each figure; the physics floor and the Python share from the same run
        assert len(r["load_avg_1min"]) == 2 and all(x >= 0 for x in r["load_avg_1min"])
        assert r["physics_floor_factor"] == pytest.approx(1 / split["physics"], rel=0.02)
        assert r["of_physics_floor"] == pytest.approx(r["realtime_factor"] / r["physics_floor_factor"], rel=0.02)
        python = sum(v for k, v in split.items() if k not in ("physics", "rendering"))
        assert r["python_s_per_sim_s"] == pytest.approx(python, rel=0.02, abs=1e-3)
    # the stream renders at 10 Hz whoever reads; grasp + return reads no frame, so on demand renders none
    assert stream["frames"] == pytest.approx(stream["sim_time_s"] * 10, abs=1.5) and stream["render_ms_per_frame"] > 0
    assert demand["frames"] == 0 and demand["wall_s"]["rendering"] == 0.0
    assert demand["outcome"] == stream["outcome"] and demand["sim_time_s"] == stream["sim_time_s"]  # same motion
    assert rt["on_demand_speedup"]["grasp_return"] == pytest.approx(
        demand["realtime_factor"] / stream["realtime_factor"], abs=1e-3)
    # the profile of one control tick: exact call counts per tick at each seam
    prof = res["tick_profile"]
    assert prof["config"] == "configs/bench_grasp_return.yaml" and prof["status"] == "SUCCESS"
    seams = {r["seam"].strip(): r for r in prof["seams"]}
    assert prof["ticks"] == round(prof["sim_time_s"] / 0.004) + 1  # a tick per control period, and the last
    assert seams["tree tick (all leaves)"]["calls_per_tick"] == 1.0
    assert seams["safety check"]["calls_per_tick"] == pytest.approx(1.0, abs=2e-3)
    # four 1 ms physics steps per 4 ms control period, a reflex query after each (the cell's settling steps too)
    assert seams["force reflex contact query"]["calls_per_tick"] == pytest.approx(4.0, abs=0.01)
    assert seams["physics step"]["calls_per_tick"] >= 4.0
    assert all(r["us_per_tick"] > 0 for r in prof["seams"] if r["calls_per_tick"] > 0)
    table = md.read_text().splitlines()
    assert table[0].startswith("`taskctl bench motion`: ") and table[4].startswith("| run | camera | load (start, end)")
    assert "grasp_return, on demand" in table[7] and "| seam | calls per tick | us per tick | us per call |" in table


def test_bench_insertion_without_a_grasp_is_one_line_and_exit_1(monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.evaluation import insertion_trials

    monkeypatch.setattr(insertion_trials, "run_tree", lambda *a, **k: SimpleNamespace(success=False, reason="slipped"))
    assert main(["bench", "insertion"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "could not be grasped (slipped)" in err[0]


def test_bench_detector_trains_and_times_a_small_detector(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "detector", "--work", str(tmp_path), "--train", "8", "--val", "4",
            "--config", str(CONFIGS / "train" / "detector.yaml"), "--set", "epochs=1", "--set", "batch_size=4",
            "--set", "input_size=[64, 48]"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["image_size"] == [320, 240] and res["generate_s"] > 0
    assert 0 < res["latency_ms"]["median"] <= res["latency_ms"]["p95"] <= res["latency_ms"]["max"]
    assert (tmp_path / "model" / "manifest.json").is_file()
    assert main(argv) == 0  # the dataset is there now: not generated again
    assert "generate_s" not in json.loads(capsys.readouterr().out)


def test_bench_eval_reports_runs_per_minute_and_where_the_time_goes(tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    assert main(["bench", "eval", "--workers", "1", "2", "--starts", "1", "--budget-s", "1", "--world", "ideal",
                 "--json", str(out)]) == 0  # exit 1 when the records differ between worker counts
    res = json.loads(out.read_text())
    assert [c["workers"] for c in res["counts"]] == [1, 2]
    assert res["identical_results"] and all(c["complete"] and c["runs"] == 2 for c in res["counts"])
    one, two = res["counts"]
    assert one["speedup"] == 1.0 and two["speedup"] == pytest.approx(two["runs_per_min"] / one["runs_per_min"], rel=0.01)
    assert one["cells_built"] == 1 and 1 <= two["cells_built"] <= 2  # one cell per worker, spiral and PPO on it
    for c in res["counts"]:
        ws = c["worker_s"]
        assert c["runs_per_min"] == pytest.approx(c["runs"] / c["wall_s"] * 60, rel=0.01)
        assert ws["cells_s"] > 0 and ws["trials_s"] > 0
        assert ws["total"] == pytest.approx(c["workers"] * c["wall_s"], abs=0.05)
        assert sum(ws[k] for k in ("startup_s", "cells_s", "trials_s", "idle_s")) == pytest.approx(ws["total"], abs=0.05)
        assert c["other_load_cores"] is not None and c["other_load_cores"] >= 0  # /proc/stat on Linux
        assert 0 < c["cpu_s_per_run"] * c["runs"] <= c["workers"] * c["wall_s"] * 1.2  # about one core a worker at most
    assert one["worker_s"]["startup_s"] == 0 and two["worker_s"]["startup_s"] > 0  # 1 worker: this process
    assert one["free_cores_bound"] == pytest.approx(1.0, abs=0.05) and 0 < two["free_cores_bound"] <= 2.0
    assert res["workload"]["command"].startswith("taskctl eval paper --out DIR --starts 1 --seed 0")


def test_list_schedule_is_the_pools_dynamic_scheduling() -> None:
    from taskctl.evaluation.bench_eval import list_schedule

    assert list_schedule([1.0, 1.0, 1.0, 1.0], 2, 0.5) == 2.5
    assert list_schedule([4.0, 1.0, 1.0, 1.0], 2, 0.0) == 4.0  # the long one first: the others fill the gap
    assert list_schedule([1.0, 1.0, 1.0, 4.0], 2, 0.0) == 5.0  # last: the tail a small evaluation pays
    assert list_schedule([2.0, 3.0], 1, 1.0) == 6.0


def test_bench_eval_from_a_log_runs_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    walls = [4.0, 1.0, 1.0, 1.0, 1.0]
    lines = [json.dumps({"header": {}})] + [json.dumps({"result": {"wall_s": w}}) for w in walls]
    (tmp_path / "trials.jsonl").write_text("\n".join(lines) + "\n")
    out = tmp_path / "proj.json"
    assert main(["bench", "eval", "--from-log", str(tmp_path), "--workers", "1", "2", "3", "--json", str(out)]) == 0
    proj = json.loads(out.read_text())
    assert proj["runs"] == 5 and proj["free_cores_bound"] == {"1": 1.0, "2": 2.0, "3": 2.0}  # 8 s, then the 4 s one
    assert main(["bench", "eval", "--from-log", str(tmp_path / "nowhere")]) == 2
    assert "no trials.jsonl there" in capsys.readouterr().err


def test_bench_eval_rejects_bad_counts(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--workers", "0"], ["--starts", "0"], ["--budget-s", "nan"]):
        assert main(["bench", "eval", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and argv[0] in err[0]


def test_bench_train_times_each_pool_and_thread_count_in_one_run(small_grid_file: Path, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "train.json"
    tiny = ["--set", f"grid={small_grid_file}", "--set", "ppo.n_envs=2", "--set", "ppo.n_steps=32",
            "--set", "ppo.batch_size=32", "--set", "ppo.n_epochs=1"]
    assert main(["bench", "train", "--config", str(CONFIGS / "train" / "ppo.yaml"), *tiny, "--steps", "128",
                 "--pools", "1", "2", "--threads", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    rows = res["variants"]
    assert [(r["image_pool"], r["threads"]) for r in rows] == [(1, 1), (2, 1)]
    for r in rows:  # two rollouts of 64 steps, timed after the warm-up one
        assert r["steps"] == 128 and r["steps_per_s"] > 0 and 0 < r["rollout_s"] < r["wall_s"]
        assert r["rollout_s"] + r["update_s"] == pytest.approx(r["wall_s"], abs=2e-3)
    assert rows[0]["speedup"] == 1.0 and res["algo"] == "ppo"
    assert "image_pool 2, 1 thread(s): 128 steps" in capsys.readouterr().out
    assert main(["bench", "train", "--config", str(CONFIGS / "train" / "ppo.yaml"), *tiny, "--pools", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--pools: 3 is not an image_pool" in err and "\n" not in err
