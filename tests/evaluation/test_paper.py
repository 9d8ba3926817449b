"""``taskctl eval paper``: aggregation on hand-made records, perturbations on a real cell,
worker-count independence, resume after an interruption, the Ray backend.

The simulated runs are small (2 spiral + 2 PPO starts, a 2 s budget, no pipeline) so the
file stays within a couple of minutes on 2 shared cores.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from taskctl.errors import ConfigError
from taskctl.evaluation.paper import PaperArgs, run_paper, trial_seed
from taskctl.evaluation.paper.aggregate import aggregate
from taskctl.evaluation.paper.log import append_record, open_log, record_key, run_id
from taskctl.evaluation.paper.report import discussion, report_markdown
from taskctl.evaluation.perturbations import LIGHTS, parse_perturbation

SMALL = PaperArgs(starts=2, methods=("spiral", "ppo"), pipeline_seeds=0, budget_s=2.0, world="ideal")


def _results(out: Path) -> dict[tuple[str, str, str, int], dict[str, Any]]:
    """Trial results by key, without the wall time (the only field allowed to differ) and the
    record's check (a hash over it)."""
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert "header" in json.loads(lines[0])
    recs = {}
    for ln in lines[1:]:
        r = json.loads(ln)
        r["result"].pop("wall_s")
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
    args = PaperArgs(starts=14, methods=("spiral", "ppo", "dqn_finetuned"), pipeline_seeds=0, perturb=("light=dim",))
    res = aggregate(args, records, {"spiral": "", "ppo": "x"}, {"dqn_finetuned": "policy folder missing"})
    s = res["methods"]["ppo"]
    assert s["n"] == 14 and s["successes"] == 13 and s["success_rate"] == pytest.approx(13 / 14, abs=1e-4)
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
    assert "| Offline PPO | 100 % | **93 %** (13/14)" in md and "not available" in md
    assert any("Offline PPO: success 93 % vs the paper's 100 % (behind it" in d for d in discussion(res))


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
    assert open_log(log, other, fresh=True) == {}


def test_cli_rejects_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.cli import main

    assert main(["eval", "paper", "--out", str(tmp_path), "--perturb", "gravity=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera_rot_deg" in err[0]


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
    assert res["complete"] and res["runs"]["this_call"] == 4
    return out


def test_outputs(serial_run: Path) -> None:
    res = json.loads((serial_run / "results.json").read_text())
    assert res["methods"]["ppo"]["success_rate"] == 1.0  # the shipped PPO from 2 starts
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
    assert res["complete"] and res["runs"]["this_call"] == 3  # only the missing ones ran
    assert (tmp_path / "trials.jsonl").read_text().startswith(before)
    assert _results(tmp_path) == _results(serial_run)
    fresh = json.loads((serial_run / "results.json").read_text())
    for m in ("spiral", "ppo"):
        a, b = res["methods"][m], fresh["methods"][m]
        assert {k: v for k, v in a.items() if k != "wall_s_mean"} == {k: v for k, v in b.items() if k != "wall_s_mean"}
    again = run_paper(SMALL, tmp_path, workers=1, progress=False, figures=False)
    assert again["runs"]["this_call"] == 0


def test_ray_backend_local_instance(serial_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'taskctl[ray]')")
    args = PaperArgs(starts=2, methods=("ppo",), pipeline_seeds=0, budget_s=2.0)
    shutil.rmtree(tmp_path, ignore_errors=True)
    res = run_paper(args, tmp_path, workers=2, backend="ray", progress=False, figures=False)
    assert res["complete"] and res["runs"]["this_call"] == 2
    ours = _results(tmp_path)
    ref = {k: v for k, v in _results(serial_run).items() if k[1] == "ppo"}
    assert ours == ref
