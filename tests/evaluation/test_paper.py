"""``taskctl eval paper``: aggregation on hand-made records, perturbations on a real cell,
worker-count independence, one cell per worker, a dead worker, resume after an interruption, the
Ray backend on a local two-node cluster.

The simulated runs are small (2 starts each of spiral, PPO policy-only and PPO assisted, a 2 s
budget, no pipeline) so the file stays within a couple of minutes on 2 shared cores.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from taskctl.core.errors import ConfigError, RunError
from taskctl.core.metrics import wilson_interval
from taskctl.evaluation.paper import PaperArgs, run_paper, trial_seed
from taskctl.evaluation.paper.aggregate import aggregate
from taskctl.evaluation.paper.executors import _execute_pool
from taskctl.evaluation.paper.log import append_record, open_log, record_key, run_id
from taskctl.evaluation.paper.report import discussion, report_markdown
from taskctl.evaluation.paper.summary import summary_markdown, write_summary
from taskctl.evaluation.paper.tasks import kept_parent, policy_id, row_label, tensors_digest
from taskctl.evaluation.perturbations import LIGHTS, parse_perturbation
from taskctl.models import resolve
from tests.evaluation.dying_task import die

SMALL = PaperArgs(starts=2, methods=("spiral", "ppo"), pipeline_seeds=0, budget_s=2.0, world="ideal")


def _results(out: Path) -> dict[tuple[str, str, str, int], dict[str, Any]]:
    """Trial results by key, without the wall times (the only fields allowed to differ: the run's
    and the cell build's in it) and the record's check (a hash over them)."""
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert "header" in json.loads(lines[0])
    recs = {}
    for ln in lines[1:]:
        r = json.loads(ln)
        r["result"].pop("wall_s")
        r["result"].pop("setup_s")
        r.pop("check")
        recs[(r["kind"], r["method"], r["perturb"], r["index"])] = r
    return recs


# -- no simulation ------------------------------------------------------------------------------


def _rec(method: str, i: int, ok: bool, path: list[list[float]], t: float, perturb: str = "") -> dict[str, Any]:
    return {"kind": "trial", "method": method, "perturb": perturb, "index": i, "start_mm": path[0] if path else [5, 0],
            "seed": i, "policy_id": "x", "result": {"success": ok, "time_s": t, "path_mm": path, "note": "n", "wall_s": 1}}


def test_aggregate_hand_made() -> None:
    straight = [[3.0, 4.0], [0.0, 0.0]]  # T = 1
    manhattan = [[3.0, 4.0], [0.0, 4.0], [0.0, 0.0]]  # T = 7 / 5
    recs = [_rec("ppo", i, True, straight if i % 2 else manhattan, 2.0) for i in range(12)]
    recs.append(_rec("ppo", 12, True, [[1.0, 0.0], [9.0, 0.0], [0.0, 0.0]], 4.0))  # T = 17: not among the 12
    recs.append(_rec("ppo", 13, False, [], 50.0))
    recs.append(_rec("ppo", 0, False, [], 50.0, perturb="light=dim"))
    records = {record_key(r): r for r in recs}
    args = PaperArgs(starts=14, methods=("spiral", "ppo", "dqn_finetuned"), pipeline_seeds=0, perturb=("light=dim",),
                     policy_only=False)
    res = aggregate(args, records, {"spiral": "", "ppo": "x"}, {"dqn_finetuned": "policy folder missing"})
    s = res["methods"]["ppo"]
    assert s["n"] == 14 and s["successes"] == 13 and s["success_rate"] == pytest.approx(13 / 14, abs=1e-4)
    assert s["success_ci95"] == [round(v, 4) for v in wilson_interval(13, 14)]
    assert s["ats_12"] == pytest.approx(1.2) and s["ats_12_n"] == 12
    assert s["ats"] == pytest.approx((6 * 1.0 + 6 * 1.4 + 17.0) / 13, abs=1e-4)
    assert s["time_s"]["mean"] == pytest.approx((12 * 2 + 4 + 50) / 14, abs=1e-4)
    assert s["time_s"]["ci95_low"] < s["time_s"]["mean"] < s["time_s"]["ci95_high"]
    assert [f["index"] for f in s["failures"]] == [13]
    assert res["methods"]["dqn_finetuned"]["available"] is False
    assert "not available" in res["methods"]["dqn_finetuned"]["reason"]
    assert res["methods"]["spiral"]["n"] == 0
    assert res["perturbations"]["light=dim"]["ppo"]["success_rate"] == 0.0
    md = report_markdown(res)
    assert "| Offline PPO + local search | **93 % [69, 99] (13/14)** | — |" in md and "not available" in md


def _trial(method: str, i: int, ok: bool, found: str | None, local: int, travel: dict[str, float],
           measured: float | None) -> dict[str, Any]:
    rec = _rec(method, i, ok, [[3.0, 4.0], [0.0, 0.0]] if ok else [], 2.0 if ok else 50.0)
    rec["result"] |= {"found_by": found, "local_searches": local, "policy_steps": 3, "travel_mm_by_phase": travel,
                      "measured_ats": measured, "stopped": None}
    return rec


def test_policy_only_rows_attribution_and_kept_parent() -> None:
    recs = [_trial("ppo", 0, True, "policy", 0, {"policy": 5.0}, 1.1),
            _trial("ppo", 1, True, "local_search", 2, {"policy": 4.0, "local spiral": 8.0}, 3.0),
            _trial("ppo", 2, True, "local_search", 1, {"policy": 2.0, "local spiral": 1.0}, 2.0),
            _trial("ppo", 3, False, None, 3, {"policy": 4.0, "local spiral": 6.0}, 4.0),
            _trial("ppo_policy_only", 0, True, "policy", 0, {"policy": 5.0}, 1.1),
            *[_trial("ppo_policy_only", i, False, None, 0, {"policy": 9.0}, None) for i in (1, 2, 3)]]
    recs[-1]["result"]["stopped"] = recs[-1]["result"]["note"] = "stopped: the gear slid off the peg top (14 mm ...)"
    recs[-2]["result"] |= {"note": "no drop after 60 policy steps", "path_mm": [[3.0, 4.0], [0.3, 0.4]]}
    args = PaperArgs(starts=4, methods=("ppo", "ppo_finetuned"), pipeline_seeds=0)
    assert args.rows() == ["ppo_policy_only", "ppo", "ppo_finetuned_policy_only", "ppo_finetuned"]
    assert args.align_overrides("ppo_policy_only") == {"local_search": False} and args.align_overrides("ppo") == {}
    # the raw row is the network alone; the decoded row adds its manifest's decodings (the feeling
    # policies' step schedule, the DQN's revisit rule), the assisted row those and the local search
    feeling = PaperArgs(starts=4, methods=("ppo_touch", "dqn_touch"), pipeline_seeds=0)
    assert feeling.rows() == ["dqn_touch_policy_only", "dqn_touch_decoded", "dqn_touch",
                              "ppo_touch_policy_only", "ppo_touch_decoded", "ppo_touch"]
    assert feeling.align_overrides("ppo_touch_policy_only") == {"local_search": False}
    assert feeling.align_overrides("ppo_touch_decoded") == {"decode": ["schedule"], "local_search": False}
    assert feeling.align_overrides("dqn_touch_decoded") == {"decode": ["schedule", "revisits"], "local_search": False}
    assert feeling.align_overrides("dqn_touch") == {"decode": ["schedule", "revisits"]}
    assert row_label("ppo_touch_decoded") == "Feeling PPO (image + wrench), policy + schedule"
    assert row_label("dqn_touch") == "Feeling DQN (image + wrench) + schedule + revisits + local search"
    assert PaperArgs(align_set=("Align.f_jam=5",)).align_overrides("ppo_touch") == {"decode": ["schedule"], "f_jam": 5}
    assert "policy_only" in args.header() and "world" in args.header()
    res = aggregate(args, {record_key(r): r for r in recs}, {"ppo": "a", "ppo_finetuned": "a"}, {},
                    {"ppo_finetuned": "ppo"})
    po, asst = res["methods"]["ppo_policy_only"], res["methods"]["ppo"]
    assert po["policy_only"] and po["success_rate"] == 0.25 and po["stopped_slid_off"] == 1
    assert po["failure_causes"] == {"the time budget ran out": 1, "the policy's step limit ran out": 1,
                                    "slid off the peg top (stopped at once)": 1}
    assert po["step_limit_end_mm_median"] == 0.5  # where the policy alone stopped: 0.5 mm from the axis
    assert asst["ats_measured"] == pytest.approx((1.1 + 3.0 + 2.0) / 3, abs=1e-4)  # over the successes only
    a = asst["attribution"]
    assert a["found_by"] == {"policy": 1, "local_search": 2}
    assert a["share_policy"] == pytest.approx(1 / 3, abs=1e-4) and a["share_local_search"] == pytest.approx(2 / 3, abs=1e-4)
    assert a["local_searches_mean"] == 1.5 and a["with_local_search"] == 3
    assert a["local_travel_share"] == pytest.approx(15 / 30)  # every trial's travel, failures included
    assert res["methods"]["ppo_finetuned"]["kept_parent"] == "ppo" and res["methods"]["ppo_finetuned"]["n"] == 0
    md = report_markdown(res)
    rows = [ln for ln in md.splitlines() if ln.startswith("| Offline PPO")]
    assert rows[0].startswith("| Offline PPO, policy only | **25 % [5, 70] (1/4)** | 100 % |")  # the paper's system
    assert "~6 s (fine-tuned)" in rows[0] and rows[0].endswith("| 3 (1) |")
    assert rows[1].startswith("| Offline PPO + local search | **75 % [30, 95] (3/4)** | — |")  # not the paper's
    assert "| 1 / 2 | 1.50 | 50 % |" in rows[1]
    assert "kept its parent" in md
    words = discussion(res)
    assert any(d.startswith("Offline PPO: alone it succeeds 25 %") and "local search in 67 %" in d for d in words)


def test_tensor_digest_ignores_the_file_layout(tmp_path: Path) -> None:
    from safetensors.numpy import save_file

    a = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.ones(3, dtype=np.float32)}
    save_file(a, tmp_path / "one.safetensors", metadata={"x": "1"})
    save_file(dict(reversed(list(a.items()))), tmp_path / "two.safetensors", metadata={"y": "2", "x": "3"})
    assert (tmp_path / "one.safetensors").read_bytes() != (tmp_path / "two.safetensors").read_bytes()
    assert tensors_digest(tmp_path / "one.safetensors") == tensors_digest(tmp_path / "two.safetensors")
    save_file({**a, "b": np.full(3, 1.0001, dtype=np.float32)}, tmp_path / "three.safetensors")
    assert tensors_digest(tmp_path / "three.safetensors") != tensors_digest(tmp_path / "one.safetensors")
    assert kept_parent({"ppo": "d1", "ppo_finetuned": "d1", "dqn": "d2", "dqn_finetuned": "d3"}) == {
        "ppo_finetuned": "ppo"}


def test_pipeline_rows_report_aligns_attribution() -> None:
    def run(i: int, found: str, steps: int, local: int) -> dict[str, Any]:
        stages = {"Return": 1.0, "Detect": 0.2, "ApproachUntilForce": 2.0, "Align": 1.5, "LowerTo": 0.1}
        return {"kind": "pipeline", "method": "pipeline", "perturb": "", "index": i, "seed": i, "start_mm": None,
                "policy_id": "p", "result": {"success": True, "status": "SUCCESS", "reason": "", "sim_time_s": 9.0,
                                             "assembly_s": 4.8, "stage1_s": 3.2, "stage2_s": 1.6, "stages": stages,
                                             "sim_wall_s": 5.0, "align": {"found_by": found, "policy_steps": steps,
                                                                          "local_searches": local}}}
    recs = [run(0, "policy", 3, 0), run(1, "local_search", 4, 1), run(2, "spiral", 60, 2)]
    args = PaperArgs(starts=1, methods=("spiral",), pipeline_seeds=3)
    pipe = aggregate(args, {record_key(r): r for r in recs}, {"spiral": ""}, {})["pipeline"]
    assert pipe["align"]["found_by"] == {"policy": 1, "local_search": 1, "spiral": 1}
    # the fallback spiral's record (its "steps" are millimetres of spiral) is not the policy's
    assert pipe["align"]["policy_steps_mean"] == 3.5 and pipe["align"]["fell_back"] == 1
    assert pipe["align"]["local_searches_mean"] == 0.5 and pipe["align"]["with_local_search"] == 1
    assert "the policy 1, the local search 1, the fallback spiral 1" in report_markdown(
        aggregate(args, {record_key(r): r for r in recs}, {"spiral": ""}, {}))
    assert pipe["success_ci95"] == [round(v, 4) for v in wilson_interval(3, 3)]


def test_pipeline_policy_is_the_task_files_unless_asked(tmp_path: Path) -> None:
    from taskctl.evaluation.paper.tasks import pipeline_policy

    config = str(Path(__file__).parents[2] / "configs" / "gear_assembly.yaml")
    assert pipeline_policy(PaperArgs(pipeline_config=config)) == "models/policies/ppo_touch"
    assert pipeline_policy(PaperArgs(pipeline_config=config, pipeline_policy="models/policies/ppo")) == (
        "models/policies/ppo")
    # the evaluation's --set reaches the pipeline runs, so it names their policy too
    assert pipeline_policy(PaperArgs(pipeline_config=config, align_set=("Align.policy=models/policies/dqn",))) == (
        "models/policies/dqn")
    spiral_only = tmp_path / "tasks" / "spiral.yaml"
    spiral_only.parent.mkdir()
    spiral_only.write_text("tree:\n  Align: {method: spiral}\n")
    (tmp_path / "run.yaml").write_text("task: tasks/spiral.yaml\n")
    with pytest.raises(ConfigError, match="no policy-driven Align node"):
        pipeline_policy(PaperArgs(pipeline_config=str(tmp_path / "run.yaml")))


def test_summary_puts_the_worlds_side_by_side(tmp_path: Path) -> None:
    recs = [_trial("ppo", 0, True, "local_search", 1, {"policy": 1.0, "local spiral": 3.0}, 2.0),
            _trial("ppo_policy_only", 0, False, None, 0, {"policy": 1.0}, None)]
    folders = []
    for world in ("realistic", "ideal"):
        args = PaperArgs(starts=1, methods=("ppo",), pipeline_seeds=0, world=world)
        res = aggregate(args, {record_key(r): r for r in recs}, {"ppo": "a"}, {})
        folders.append(tmp_path / world)
        folders[-1].mkdir()
        (folders[-1] / "results.json").write_text(json.dumps(res))
    text = write_summary(folders, tmp_path / "report.md")
    assert (tmp_path / "report.md").read_text() == text
    table = [ln for ln in text.splitlines() if ln.startswith("| Offline PPO")]
    assert table[0].startswith("| Offline PPO, policy only | 100 %")  # policy only first, the paper beside it
    assert "[realistic](realistic/report.md)" in text and "Align's local search is a small" in text
    assert "- ideal: Offline PPO: alone it succeeds 0 %" in text
    # the runs' weights ("a") are not the shipped PPO's: every PPO cell says so; the same runs
    # with the shipped weights' digest are not marked
    shipped = policy_id("ppo")[0]
    assert shipped and f"*not the shipped policy* (tensors a, shipped {shipped[:8]})" in table[0]
    runs = [json.loads((f / "results.json").read_text()) for f in folders]
    for r in runs:
        for m in r["methods"].values():
            m["policy_id"] = shipped
    same = summary_markdown(["realistic", "ideal"], runs, ["r.md", "i.md"], shipped={"ppo": shipped})
    assert "not the shipped policy" not in "\n".join(ln for ln in same.splitlines() if ln.startswith("| Offline PPO"))
    with pytest.raises(ConfigError, match="results.json"):
        write_summary([tmp_path / "nowhere"], tmp_path / "x.md")


def test_perturbation_parsing_and_seeds() -> None:
    assert parse_perturbation("camera_rot_deg=1").key == "camera_rot_deg=1"
    assert parse_perturbation("light=dim").backend() == {"scene": {"look": LIGHTS["dim"]}}
    yaw = parse_perturbation("platform_yaw_deg=3").backend()["scene"]["platform"]["yaw"]
    assert yaw == pytest.approx(np.radians(3))
    for bad in ("camera_rot=1", "light=purple", "ft_noise_n=abc", "ft_bias_n=-1", "nothing"):
        with pytest.raises(ConfigError):
            parse_perturbation(bad)
    assert trial_seed(0, 3) == trial_seed(0, 3) != trial_seed(0, 4)
    assert trial_seed(0, 3, "light=dim") != trial_seed(0, 3) != trial_seed(1, 3)


def test_log_header_and_torn_line(tmp_path: Path) -> None:
    log = tmp_path / "trials.jsonl"
    assert open_log(log, SMALL.header(), fresh=False) == {}
    rec = _rec("ppo", 0, True, [[1.0, 0.0], [0.0, 0.0]], 1.0)
    with open(log, "a") as fh:
        append_record(fh, rec, run_id(SMALL.header()))
        fh.write('{"kind": "trial", "meth')  # killed mid-write
    done = open_log(log, SMALL.header(), fresh=False)
    assert list(done) == [("trial", "ppo", "", 0)]
    assert log.read_text().endswith("}\n") and len(log.read_text().splitlines()) == 2
    other = PaperArgs(starts=3, methods=("spiral", "ppo"), pipeline_seeds=0, budget_s=2.0).header()
    with pytest.raises(ConfigError, match="starts: 2 now 3"):
        open_log(log, other, fresh=False)
    for changed in ({"world": "realistic"}, {"policy_only": False}, {"align_set": ("Align.micro_radius_mm=2",)}):
        with pytest.raises(ConfigError, match=next(iter(changed))):  # no stale record mixed in
            open_log(log, dataclasses.replace(SMALL, **changed).header(), fresh=False)
    assert open_log(log, other, fresh=True) == {}


def test_cli_rejects_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.cli import main

    assert main(["eval", "paper", "--out", str(tmp_path), "--perturb", "gravity=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera_rot_deg" in err[0]
    for bad in ("Grasp.speed=1", "Align.no_such_key=1"):
        assert main(["eval", "paper", "--out", str(tmp_path / "x"), "--set", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and bad.split("=")[0].split(".")[-1] in err[0]
    assert not (tmp_path / "x").exists()  # rejected before anything is written


# -- a real cell ------------------------------------------------------------------------------


def test_perturbations_change_the_cell() -> None:
    from hw import registry

    # the pybullet system (camera.pose), ideal: the perturbation's own effect, without sensor noise
    sys: Any = registry.create({"type": "pybullet", "world": "ideal"}, "test")
    sys.configure()
    sys.activate()
    try:
        cam = sys.camera
        X_HC = cam.X_HC.copy()
        nominal = cam.pose()
        undo = parse_perturbation("camera_rot_deg=2").install(sys, np.random.default_rng(0))
        moved = cam.pose()
        R = nominal[:3, :3].T @ moved[:3, :3]
        assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) == pytest.approx(2.0, abs=1e-6)
        assert np.array_equal(cam.X_HC, X_HC)  # the controller's mount is the nominal one
        undo()
        assert np.allclose(cam.pose(), nominal)

        undo = parse_perturbation("ft_bias_n=0.5").install(sys, np.random.default_rng(0))
        f0 = sys.ft.read_raw().force
        assert np.allclose(sys.ft.zero().force, f0)  # the tare reads without the drift ...
        assert np.linalg.norm(sys.ft.read().force) == pytest.approx(0.5)  # ... which then appears
        undo()
        assert np.allclose(sys.ft.read_raw().force, f0)

        undo = parse_perturbation("ft_noise_n=0.2").install(sys, np.random.default_rng(0))
        noise = np.array([sys.ft.read_raw().force - f0 for _ in range(400)])
        assert noise.std() == pytest.approx(0.2, rel=0.15)
        undo()
        assert len(sys.ft.faults) == 0
    finally:
        sys.shutdown()


# -- small simulated runs -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("serial")
    res = run_paper(SMALL, out, workers=1, progress=False)
    assert res["complete"] and res["runs"]["this_call"] == 6  # ppo policy only, ppo assisted, spiral: 2 starts each
    return out


def test_outputs(serial_run: Path) -> None:
    res = json.loads((serial_run / "results.json").read_text())
    assert res["methods"]["ppo"]["success_rate"] == 1.0  # the shipped PPO from 2 starts
    assert res["methods"]["ppo_policy_only"]["policy_only"] and res["methods"]["ppo"]["attribution"] is not None
    recs = _results(serial_run)
    assert all(r["result"]["local_searches"] == 0 for k, r in recs.items() if k[1] == "ppo_policy_only")
    assert all("measured_ats" in r["result"] and "stopped" in r["result"] for k, r in recs.items())
    for f in res["figures"].values():
        assert (serial_run / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (serial_run / "report.md").read_text()
    assert "taskctl eval paper --out" in md and "--budget-s 2" in md and "(robustness.png)" in md


def test_worker_count_does_not_change_results(serial_run: Path, tmp_path: Path) -> None:
    run_paper(SMALL, tmp_path, workers=2, progress=False, figures=False)
    assert _results(tmp_path) == _results(serial_run)


def test_resume_after_interruption(serial_run: Path, tmp_path: Path) -> None:
    first = run_paper(SMALL, tmp_path, workers=1, progress=False, max_trials=1, figures=False)
    assert not first["complete"] and first["runs"]["done"] == 1
    before = (tmp_path / "trials.jsonl").read_text()
    with open(tmp_path / "trials.jsonl", "a") as fh:
        fh.write('{"kind": "trial", "method": "pp')  # and it was killed while writing the next one
    res = run_paper(SMALL, tmp_path, workers=1, progress=False, figures=False)
    assert res["complete"] and res["runs"]["this_call"] == 5  # only the missing ones ran
    assert (tmp_path / "trials.jsonl").read_text().startswith(before)
    assert _results(tmp_path) == _results(serial_run)
    fresh = json.loads((serial_run / "results.json").read_text())
    for m in ("spiral", "ppo", "ppo_policy_only"):
        a, b = res["methods"][m], fresh["methods"][m]
        assert {k: v for k, v in a.items() if k != "wall_s_mean"} == {k: v for k, v in b.items() if k != "wall_s_mean"}
    again = run_paper(SMALL, tmp_path, workers=1, progress=False, figures=False)
    assert again["runs"]["this_call"] == 0


def test_a_rows_changed_align_settings_rerun_that_row_alone(serial_run: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A row's Align settings are part of its trials' identity: after they change, a resume
    reruns that method's rows and keeps the others' records."""
    from taskctl.evaluation.paper import tasks

    (tmp_path / "trials.jsonl").write_text((serial_run / "trials.jsonl").read_text())
    assert run_paper(SMALL, tmp_path, workers=1, progress=False, figures=False)["runs"]["this_call"] == 0
    before = tasks.PaperArgs.align_overrides

    def changed(self: PaperArgs, row: str) -> dict[str, Any]:
        return {**before(self, row), **({"f_jam": 5.0} if row.startswith("ppo") else {})}

    monkeypatch.setattr(tasks.PaperArgs, "align_overrides", changed)
    res = run_paper(SMALL, tmp_path, workers=1, progress=False, figures=False)
    assert res["complete"] and res["runs"]["this_call"] == 4  # ppo policy only and assisted, 2 starts each
    recs = [json.loads(ln) for ln in (tmp_path / "trials.jsonl").read_text().splitlines()[1:]]
    latest = {record_key(r): r for r in recs}
    assert all(r["align"]["f_jam"] == 5.0 for k, r in latest.items() if k[1].startswith("ppo"))
    assert all("f_jam" not in r["align"] for k, r in latest.items() if k[1] == "spiral")


def test_a_dead_worker_is_an_error_not_a_hang() -> None:
    tasks = [{"index": i} for i in range(4)]
    with pytest.raises(RunError, match="a worker process died.*rerun the same command to resume"):
        list(_execute_pool(tasks, 2, fn=die))


def test_eval_align_gives_eval_papers_trials_record_for_record(serial_run: Path) -> None:
    """One cell per (seed, start, method, settings): eval align's policy-only run of the same
    starts repeats eval paper's policy-only row, and every cell is held out (a seed of its own)."""
    from taskctl.evaluation.align import eval_align_sim
    from taskctl.trials.stage2 import cell_seed

    res = eval_align_sim("ppo", SMALL.starts, SMALL.seed, progress=False, world="ideal", policy_only=True,
                         budget_s=SMALL.budget_s)
    paper = _results(serial_run)
    for i, t in enumerate(res["trials"]):
        rec = paper[("trial", "ppo_policy_only", "", i)]
        assert rec["seed"] == cell_seed(SMALL.seed, i) == t["cell"]["scene_seed"]
        # the same trial: every field equal; the measured tool path (FK of the measured joints,
        # rounded to 0.1 um) within one rounding step, as a float's last bits may differ with what
        # the process computed before (this cell ran three rows in eval paper, one here)
        mine = {k: v for k, v in t.items() if k not in ("start_mm", "measured_path_mm")}
        assert mine == {k: v for k, v in rec["result"].items() if k != "measured_path_mm"}
        assert np.allclose(t["measured_path_mm"], rec["result"]["measured_path_mm"], atol=1.01e-4, rtol=0)
    assert res["decoding"] == {"schedule": None, "revisits": False} and res["policy_only"]
    assert res["cells_seen_in_training"] == 0 and res["world"] == "ideal"
    assert len({t["cell"]["scene_seed"] for t in res["trials"]}) == SMALL.starts


def test_cells_are_built_once_per_worker(serial_run: Path) -> None:
    recs = [json.loads(ln)["result"] for ln in (serial_run / "trials.jsonl").read_text().splitlines()[1:]]
    built = [r for r in recs if r["setup_s"] > 0]
    # each start has a held-out cell of its own, built (and its stage 1 run) once for all three rows
    assert len(recs) == 6 and len(built) == 2
    assert len({json.dumps(r["cell"], sort_keys=True) for r in recs}) == 2
    assert all(0 <= r["setup_s"] < r["wall_s"] for r in recs)


@pytest.fixture
def ray_cluster(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A Ray cluster of two nodes with one CPU each on this machine (as `ray start --head` and
    `ray start --address` would make on two); its address in RAY_ADDRESS, as `--address auto` reads it."""
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # read at import: the nodes listen on 127.0.0.1 only
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")  # nothing sent out
    try:
        from ray.cluster_utils import Cluster
    except ModuleNotFoundError:
        if os.environ.get("CI"):
            pytest.fail("Ray is not installed, but CI installs the ray extra (Makefile: pip install -e '.[dev,ray]')")
        pytest.skip("Ray is not installed (pip install 'taskctl[ray]'); CI installs it and runs this test")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # inherited by the nodes' workers
    sigterm = signal.getsignal(signal.SIGTERM)  # the nodes started in this process install their own
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        monkeypatch.setenv("RAY_ADDRESS", cluster.address)
        yield cluster.address
    finally:
        try:
            import ray

            if ray.is_initialized():  # a failed run's driver: the cluster refuses to stop under it
                ray.shutdown()
            cluster.shutdown()
        finally:
            signal.signal(signal.SIGTERM, sigterm)


def test_ray_cluster_gives_the_local_backends_results(serial_run: Path, tmp_path: Path, ray_cluster: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.cli import main

    argv = ["eval", "paper", "--out", str(tmp_path), "--starts", "2", "--methods", "spiral", "ppo",
            "--pipeline-seeds", "0", "--budget-s", "2", "--world", "ideal", "--no-progress",
            "--backend", "ray", "--address", "auto"]
    before = signal.getsignal(signal.SIGTERM)
    assert main(argv) == 0
    assert "6/6 runs done" in capsys.readouterr().out
    assert _results(tmp_path) == _results(serial_run)  # the same records as one local worker's
    assert signal.getsignal(signal.SIGTERM) is before  # Ray's handler is not left behind


def test_ray_address_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from taskctl.cli import main

    assert main(["eval", "paper", "--out", str(tmp_path / "a"), "--address", "auto"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only with --backend ray" in err[0]
    if importlib.util.find_spec("ray") is None:
        assert main(["eval", "paper", "--out", str(tmp_path / "b"), "--backend", "ray", "--starts", "1",
                     "--methods", "spiral", "--pipeline-seeds", "0", "--no-progress"]) == 2
        assert "pip install 'taskctl[ray]'" in capsys.readouterr().err
        return
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # and no cluster is running here (the fixture's is gone)
    assert main(["eval", "paper", "--out", str(tmp_path / "b"), "--backend", "ray", "--address", "auto",
                 "--starts", "1", "--methods", "spiral", "--pipeline-seeds", "0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--address auto: no Ray cluster there" in err[-1] and "ray start --head" in err[-1]


def test_the_feeling_dqn_manifest_names_the_schedule_it_was_chosen_through() -> None:
    """The decoded rows read the schedule from the policy's manifest: the one its training config
    scored it through (configs/train/dqn_touch.yaml)."""
    from pathlib import Path

    from taskctl.core import config as cfg
    from taskctl.policy.weights import read_manifest
    from taskctl.training.rl_config import TrainConfig

    conf = cfg.load(TrainConfig, Path(__file__).resolve().parents[2] / "configs/train/dqn_touch.yaml")
    _, manifest = read_manifest(resolve("models/policies/dqn_touch"))
    assert manifest["decoding"]["schedule"] == {"step_decay": conf.env.eval_step_decay,
                                                "step_min_gain": conf.env.eval_step_min_gain}


def test_the_report_names_the_rows_run_with_the_revisit_rule_and_its_count() -> None:
    from taskctl.evaluation.paper.report import revisit_words

    rows = {"dqn_touch_policy_only": {"label": "Feeling DQN, policy only", "n": 100,
                                      "align": {"decode": ["schedule", "revisits"]},
                                      "revisits_avoided": {"steps": 61, "trials": 21}},
            "ppo_touch": {"label": "Feeling PPO", "n": 100, "align": {"decode": ["schedule"]},
                          "revisits_avoided": {"steps": 0, "trials": 0}}}
    words = revisit_words({"methods": rows})
    assert words is not None and "Feeling DQN, policy only: 61 steps in 21 trials" in words and "PPO" not in words
    assert revisit_words({"methods": {"ppo_touch": rows["ppo_touch"]}}) is None


def test_quick_is_every_row_on_fewer_starts_and_fits_its_budget(tmp_path: Path) -> None:
    """`eval paper --quick`'s sizes, its rows against the default's, and its wall time projected
    from the committed full run's per-run wall times (nothing is run)."""
    from taskctl.cli import build_parser
    from taskctl.commands.eval import sized
    from taskctl.evaluation.paper.runner import planned_tasks
    from taskctl.evaluation.paper.tasks import PARENT, QUICK, QUICK_BUDGET_S, QUICK_WORKERS

    parse = build_parser().parse_args
    quick = sized(parse(["eval", "paper", "--quick", "--out", str(tmp_path)]))
    full = sized(parse(["eval", "paper", "--out", str(tmp_path)]))
    assert (quick.starts, quick.pipeline_seeds, quick.perturb_starts) == (12, 4, 6) == tuple(QUICK.values())
    assert (full.starts, full.pipeline_seeds, full.perturb_starts) == (100, 20, 30)  # the paper's default stays
    given = sized(parse(["eval", "paper", "--quick", "--starts", "3", "--out", str(tmp_path)]))
    assert (given.starts, given.pipeline_seeds) == (3, 4)  # a size on the command line wins
    assert quick.methods == full.methods

    def args(ns: Any) -> PaperArgs:
        return PaperArgs(starts=ns.starts, pipeline_seeds=ns.pipeline_seeds, perturb_starts=ns.perturb_starts)

    q_tasks, f_tasks = planned_tasks(args(quick)), planned_tasks(args(full))
    rows = {t["method"] for t in f_tasks}
    assert {t["method"] for t in q_tasks} == rows and "pipeline" in rows and "spiral" in rows
    per_row: dict[str, int] = {}
    for t in q_tasks:
        per_row[t["method"]] = per_row.get(t["method"], 0) + 1
    assert per_row.pop("pipeline") == 4 and set(per_row.values()) == {12}
    # the same starts as the full run's first ones: a quick row is the full row's beginning
    first = {(t["method"], t["index"]): t["start_mm"] for t in f_tasks if t["kind"] == "trial"}
    assert all(first[(t["method"], t["index"])] == t["start_mm"] for t in q_tasks if t["kind"] == "trial")
    # projected wall time: each run's measured wall time in the committed 100-start run (a
    # fine-tune's row priced as its parent's, the step-history PPO's as the feeling PPO's: the same
    # network and touch, and its trials shorter on held-out cells, 5.5 s against 7.5 s), shared by
    # the workers, plus their start-up
    log = Path("docs/results/realistic/trials.jsonl")
    wall = {(r["method"], r["index"]): float(r["result"]["wall_s"])
            for r in (json.loads(line) for line in log.read_text().splitlines()[1:] if line.strip())}

    def priced(t: dict[str, Any]) -> float:
        row = t["method"].replace("_decoded", "_policy_only")  # the same run without the local search
        for ft, parent in PARENT.items():
            row = row.replace(ft, parent)
        row = row.replace("ppo_touch_history", "ppo_touch")
        return wall[(row, t["index"])]

    # each held-out cell is built and its stage 1 (grasp, return, detect) run once for all its
    # rows: its wall time measured in the committed held-out run (on a loaded machine, so an upper bound)
    heldout = json.loads(Path("docs/results/heldout_7301/ppo_touch_raw.json").read_text())
    per_cell = heldout["cells_built_s"] / heldout["starts"]
    cells = {(t["perturb"], t["index"]) for t in q_tasks if t["kind"] == "trial"}
    startup_s = 30.0  # an allowance per worker: spawn, imports, the models
    projected = (sum(priced(t) for t in q_tasks) + per_cell * len(cells)) / QUICK_WORKERS + startup_s
    assert projected <= QUICK_BUDGET_S * 0.9, projected  # a margin for the longest run at the end
