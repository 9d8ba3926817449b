"""`taskctl sample` and `taskctl eval align` (physics sim and --offline) end to end through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hw import registry
from taskctl.cli import main
from taskctl.training.grid import load_grid


@pytest.fixture(scope="module")
def small_grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 x 5 grid of real wrist images at the policies' 64 x 64, sampled in the sim."""
    out = tmp_path_factory.mktemp("grid") / "grid.npz"
    code = main(["sample", "--out", str(out), "--seed", "0", "--no-progress",
                 "--set", "rows=4", "--set", "cols=5", "--set", "target_rc=[2, 2]"])
    assert code == 0
    return out


def test_sample_records_an_image_at_every_grid_point(small_grid: Path) -> None:
    g = load_grid(small_grid)
    assert (g.n_rows, g.n_cols) == (4, 5) and g.target_rc == (2, 2)
    assert g.images.shape == (4, 5, 64, 64, 3) and g.images.dtype == np.uint8
    assert g.pitch == pytest.approx(0.001)
    # the camera moves 1 mm between points: neighbouring images differ, and none is blank
    assert all(g.images[r, c].std() > 1.0 for r in range(4) for c in range(5))
    assert not np.array_equal(g.images[2, 2], g.images[2, 3])
    assert g.meta["wall_time_s"] > 0
    # the split: the teach-in apart from the grid, whose throughput is reported on its own
    assert 0 < g.meta["teach_wall_s"] < g.meta["wall_time_s"] and g.meta["points"] == 20
    # (each of the three is rounded to 10 ms on its own: their sum may be off by 15 ms)
    assert g.meta["grid_wall_s"] <= g.meta["wall_time_s"] - g.meta["teach_wall_s"] + 0.016
    assert g.meta["points_per_s"] == pytest.approx(20 / g.meta["grid_wall_s"], rel=0.01)
    # the teach-in found the peg by itself (detect, approach, search): within the 0.15 mm play
    # plus the probes' resolution of the true axis (truth read here for scoring only)
    system = registry.create({"type": "pybullet", "scene": {"seed": 0}}, "test")
    system.configure()
    try:
        assert system.truth is not None
        true_xy = system.truth.peg_top()[:2]
    finally:
        system.shutdown()
    err = float(np.linalg.norm(np.asarray(g.meta["taught_centre_m"]) - true_xy))
    assert err < 0.25e-3, f"taught centre {err * 1e3:.3f} mm from the peg axis"
    assert "true_peg_m" not in g.meta


def test_eval_align_offline_on_a_sampled_grid(small_grid: Path, tmp_path: Path) -> None:
    out = tmp_path / "offline.json"
    code = main(["eval", "align", "--method", "ppo", "--offline", "--grid", str(small_grid), "--starts", "5",
                 "--seed", "1", "--json", str(out)])
    assert code == 0
    res = json.loads(out.read_text())
    assert res["method"] == "ppo" and res["mode"] == "offline" and res["starts"] == 5
    assert 0.0 <= res["success_rate"] <= 1.0
    # the paper's grid env moves by whole cells: Align's step schedule is refused, by name
    assert main(["eval", "align", "--method", "ppo", "--offline", "--grid", str(small_grid), "--set",
                 "Align.step_decay=0.5"]) == 2


def test_eval_align_in_the_sim_writes_the_issue_schema(tmp_path: Path) -> None:
    out = tmp_path / "sim.json"
    code = main(["eval", "align", "--method", "ppo", "--starts", "2", "--seed", "0", "--json", str(out),
                 "--no-progress"])
    assert code == 0
    res = json.loads(out.read_text())
    assert {"method", "starts", "success_rate", "time_s", "ats", "trials"} <= set(res)
    assert set(res["time_s"]) >= {"mean", "median", "p95"}
    assert res["method"] == "ppo" and res["starts"] == 2 and len(res["trials"]) == 2
    assert res["success_rate"] == 1.0  # the shipped PPO from two random starts
    for t in res["trials"]:
        assert set(t) >= {"start_mm", "success", "time_s", "path_mm"}
        assert t["success"] and 0 < t["time_s"] < 50
        # the path starts at the start offset and ends within the play of the peg axis
        assert t["path_mm"][0] == pytest.approx(t["start_mm"], abs=0.05)
        assert np.hypot(*t["path_mm"][-1]) < 0.3
    assert 1.0 <= res["ats"] < 2.0
    # the measured tool path includes everything the servo did: never shorter than the set-points'
    assert res["ats_measured"] is not None and res["ats_measured"] >= res["ats"] - 1e-6
    assert 0.0 <= res["success_ci95"][0] <= res["success_rate"] <= res["success_ci95"][1] <= 1.0


def test_sample_with_touch_records_the_wrench_and_where_the_bore_drops(tmp_path: Path) -> None:
    out = tmp_path / "touch.npz"
    code = main(["sample", "--config", "configs/sample_touch.yaml", "--out", str(out), "--seed", "0", "--no-progress",
                 "--set", "rows=3", "--set", "cols=5", "--set", "target_rc=[1, 2]",
                 "--set", "fine_pitch_mm=0.25", "--set", "fine_half_mm=0.5"])
    assert code == 0
    g = load_grid(out)
    assert g.touched and g.wrench is not None and g.dropped is not None and g.fine is not None
    assert g.fine.dropped.shape == (5, 5) and g.fine.pitch == pytest.approx(2.5e-4)
    # the bore drops over the peg at the taught centre only (0.25 mm off is outside the 0.15 mm play)
    assert g.fine.dropped[2, 2] and g.fine.dropped.sum() == 1 and g.dropped[1, 2] and g.dropped.sum() == 1
    # elsewhere it rests on the peg top under the 3 N push, and the contact pushes it outwards
    rest = g.wrench[~g.dropped]
    assert np.all(rest[:, 2] > 2.0) and np.all(rest[:, 2] < 4.0)
    assert g.wrench[1, 0, 0] < -0.05 < 0.05 < g.wrench[1, 4, 0]  # 2 mm to -x: pushed to -x; to +x: +x
    assert g.wrench[1, 0, 4] > 0 > g.wrench[1, 4, 4]  # and its moment about y, the other way round
    assert g.meta["touch"]["press_force"] == 3.0 and g.meta["touch"]["fine_dropped_nodes"] == 1


def test_eval_align_under_a_perturbation_records_it_and_refuses_it_offline(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "yaw.json"
    code = main(["eval", "align", "--method", "ppo", "--policy", "models/policies/ppo_touch", "--policy-only",
                 "--starts", "1", "--seed", "0", "--perturb", "platform_yaw_deg=3", "--json", str(out),
                 "--no-progress"])
    assert code == 0
    res = json.loads(out.read_text())
    assert res["perturb"] == "platform_yaw_deg=3" and res["policy_only"] and len(res["trials"]) == 1
    assert res["backend"]["scene"]["platform"]["yaw"] == pytest.approx(np.radians(3.0))
    assert "platform_yaw_deg=3" in capsys.readouterr().out
    for argv, needle in ((["--perturb", "platform_yaw=3"], "expected NAME=VALUE with NAME one of"),
                         (["--perturb", "platform_yaw_deg=3", "--offline"], "--offline replays a grid file")):
        assert main(["eval", "align", "--method", "ppo", "--starts", "1", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err
