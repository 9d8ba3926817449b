"""The touch record: grid format 2, the touch env, its exact evaluation, feeling policies' files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from taskctl.core.errors import DatasetError, ModelError
from taskctl.policy.actions import FINE_OFFSETS, discrete_offsets
from taskctl.policy.observation import wrench_features
from taskctl.training.grid import FineGrid, GridData, load_grid, make_synthetic_grid, save_grid
from taskctl.training.touch_env import (
    TouchGridEnv,
    TouchRecord,
    evaluate_touch,
    rotate_image,
    touch_starts,
)


def _wrench_at(x: float, y: float) -> np.ndarray:
    """A contact-like wrench: 3 N up, 0.3 N pushing the gear away from the axis, its moment."""
    d = math.hypot(x, y)
    u = (x / d, y / d) if d > 0 else (0.0, 0.0)
    return np.array([0.3 * u[0], 0.3 * u[1], 3.0, 0.01 * u[1], -0.01 * u[0], 0.0], np.float32)


def touch_grid(rows: int = 7, cols: int = 9, k: int = 6, hole: tuple[float, float] = (0.0, 0.0)) -> GridData:
    """A synthetic touch record: the scene's images, a wrench that points away from ``hole``
    (m, from the taught centre), drops within 0.14 mm of it."""
    g = make_synthetic_grid(n_rows=rows, n_cols=cols, image_size=16, seed=1)
    tr, tc = g.target_rc
    wrench = np.zeros((rows, cols, 6), np.float32)
    dropped = np.zeros((rows, cols), bool)
    for r in range(rows):
        for c in range(cols):
            x, y = (c - tc) * g.pitch - hole[0], (r - tr) * g.pitch - hole[1]
            wrench[r, c], dropped[r, c] = _wrench_at(x, y), math.hypot(x, y) <= 1.4e-4
    n = 2 * k + 1
    fw = np.zeros((n, n, 6), np.float32)
    fd = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(n):
            x, y = (j - k) * 1e-4 - hole[0], (i - k) * 1e-4 - hole[1]
            fw[i, j], fd[i, j] = _wrench_at(x, y), math.hypot(x, y) <= 1.4e-4
    fine = FineGrid(images=np.repeat(np.repeat(g.images[tr:tr + 1, tc:tc + 1], n, 0), n, 1), wrench=fw,
                    dropped=fd, pitch=1e-4)
    return GridData(images=g.images, pitch=g.pitch, target_rc=g.target_rc, meta={"touch": {"lift": 3e-4, "press_force": 3.0, "rest_time": 0.06}},
                    wrench=wrench, dropped=dropped, fine=fine)


def test_a_touch_record_survives_the_file_and_a_format_1_grid_still_loads(tmp_path: Path) -> None:
    g = touch_grid()
    back = load_grid(save_grid(tmp_path / "t.npz", g))
    assert back.touched and back.fine is not None and g.fine is not None
    assert np.array_equal(back.wrench, g.wrench) and np.array_equal(back.fine.dropped, g.fine.dropped)
    assert back.fine.pitch == pytest.approx(1e-4)
    plain = load_grid(save_grid(tmp_path / "p.npz", make_synthetic_grid(image_size=8)))
    assert not plain.touched and int(np.load(tmp_path / "p.npz")["version"]) == 1


def test_an_incomplete_or_non_finite_touch_record_is_refused_by_name(tmp_path: Path) -> None:
    g = touch_grid()
    with pytest.raises(DatasetError, match="touch record needs all"):
        GridData(images=g.images, target_rc=g.target_rc, wrench=g.wrench, dropped=g.dropped)
    bad = g.wrench.copy() if g.wrench is not None else None
    assert bad is not None
    bad[0, 0, 2] = np.nan
    with pytest.raises(DatasetError, match="'wrench'.*NaN"):
        GridData(images=g.images, target_rc=g.target_rc, wrench=bad, dropped=g.dropped, fine=g.fine)
    path = save_grid(tmp_path / "t.npz", g)
    arrays = dict(np.load(path))
    del arrays["fine_dropped"]
    np.savez(tmp_path / "cut.npz", **arrays)
    with pytest.raises(DatasetError, match="missing key.*fine_dropped"):
        load_grid(tmp_path / "cut.npz")


def test_the_record_locates_the_hole_from_its_own_drops_and_success_is_the_real_play() -> None:
    rec = TouchRecord(touch_grid(hole=(1e-4, 0.0)))
    assert rec.hole == pytest.approx([1e-4, 0.0], abs=1e-9)  # the drops' centroid, not the taught centre
    assert rec.success(np.array([1e-4 + 1.4e-4, 0.0]))
    assert not rec.success(np.array([1e-4 + 1.6e-4, 0.0]))  # 0.16 mm off: blocked, as the peg blocks it
    assert not rec.success(np.array([0.0, 0.0]) + 5e-4)


def test_observations_come_from_the_fine_grid_near_the_hole_and_the_coarse_one_beyond() -> None:
    g = touch_grid()
    rec = TouchRecord(g)
    assert g.fine is not None and g.wrench is not None
    _, w = rec.observe(np.array([2e-4, 0.0]))
    assert np.array_equal(w, wrench_features(g.fine.wrench[6, 8, :3], g.fine.wrench[6, 8, 3:]))
    _, w = rec.observe(np.array([2.2e-3, 0.0]))
    tr, tc = g.target_rc
    assert np.array_equal(w, wrench_features(g.wrench[tr, tc + 2, :3], g.wrench[tr, tc + 2, 3:]))


def test_the_env_ends_on_the_play_and_penalises_leaving_the_grid() -> None:
    env = TouchGridEnv(touch_grid(), action_mode="continuous", max_step=0.005)
    obs, info = env.reset(seed=0, options={"start": (3e-4, 0.0)})
    assert set(obs) == {"image", "wrench"} and obs["wrench"].dtype == np.float32
    _, reward, terminated, _, info = env.step(np.array([-0.3e-3 / 0.005, 0.0]))
    assert terminated and reward == 1.0 and info["is_success"]
    env.reset(seed=0, options={"start": (3e-3, 0.0)})
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0]))
    assert terminated and info["out_of_bounds"] and reward < -9
    d = TouchGridEnv(touch_grid(), action_mode="discrete")
    assert d.action_space.n == 12 and d.action_to_offset(1) == (0.0002, 0.0)


def test_evaluate_touch_an_oracle_that_reads_the_wrench_succeeds_and_standing_still_fails() -> None:
    g = touch_grid()
    starts = touch_starts(g, 40, seed=3)
    assert all(math.hypot(*s) >= 5e-4 for s in starts)  # held out: off the nodes, away from the hole

    class FeelTheWay:  # steps against the wrench's lateral push, 0.1 mm at a time near the hole
        def predict_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
            f = obs["wrench"][:, :2] * 10.0  # N
            u = -f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-9)
            return u * 1e-4

    class Still:
        def predict_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
            return np.zeros((len(obs["wrench"]), 2))

    ok = evaluate_touch(FeelTheWay(), g, starts=starts[:10] * 0.2, max_steps=60)  # within 1 mm: fine steps
    assert ok["success_rate"] == 1.0 and ok["ats"] is not None and ok["ats"] < 1.3
    still = evaluate_touch(Still(), g, starts=starts, max_steps=5)
    assert still["success_rate"] == 0.0 and still["n_timeout"] == 40 and still["median_final_error_mm"] > 0.5


def test_the_fine_action_table_reaches_every_point_within_the_play() -> None:
    assert discrete_offsets("fine") == FINE_OFFSETS and len(FINE_OFFSETS) == 12
    assert math.hypot(0.1e-3, 0.1e-3) < 0.15e-3  # the 0.2 mm lattice's worst case lies inside the play
    with pytest.raises(ValueError, match="unknown action table"):
        discrete_offsets("coarse")


def test_the_progress_term_pays_per_millimetre_closed_and_leaves_the_paper_reward_alone() -> None:
    g = touch_grid()
    plain = TouchGridEnv(g, action_mode="discrete")
    shaped = TouchGridEnv(g, action_mode="discrete", progress=1.0, gamma=0.9)
    rewards = []
    for env in (plain, shaped):
        env.reset(seed=0, options={"start": (1.0e-3, 0.5e-3)})
        _, towards, *_ = env.step(0)  # -0.2 mm along x: 0.2 mm closer to the hole
        _, away, *_ = env.step(1)  # back
        rewards.append((towards, away))
    (p_to, p_away), (s_to, s_away) = rewards
    d0, d1 = math.hypot(1.0e-3, 0.5e-3), math.hypot(0.8e-3, 0.5e-3)
    assert s_to - p_to == pytest.approx((d0 - 0.9 * d1) / 1e-3)  # gamma * phi(s') - phi(s), phi = -d / 1 mm
    assert s_away - p_away == pytest.approx((d1 - 0.9 * d0) / 1e-3)
    assert s_to > 0.15 > p_to + 0.1 and s_away < p_away  # the fine move is now worth telling apart
    with pytest.raises(ValueError, match="progress"):
        TouchGridEnv(g, progress=-1.0)


def test_the_travel_term_pays_per_millimetre_moved_whichever_way() -> None:
    g = touch_grid()
    plain = TouchGridEnv(g, action_mode="continuous")
    paying = TouchGridEnv(g, action_mode="continuous", travel=0.1)
    steps = [(-0.4, 0.0), (0.2, 0.2)]  # 2 mm towards the hole, then 1.41 mm diagonally away
    got = []
    for env in (plain, paying):
        env.reset(seed=0, options={"start": (3.0e-3, 0.5e-3)})
        got.append([env.step(np.array(a, np.float32))[1] for a in steps])
    assert got[0][0] - got[1][0] == pytest.approx(0.1 * 2.0)
    assert got[0][1] - got[1][1] == pytest.approx(0.1 * math.hypot(1.0, 1.0))
    with pytest.raises(ValueError, match="travel"):
        TouchGridEnv(g, travel=-0.1)


def test_the_quadratic_curve_keeps_the_reach_and_refines_the_short_steps() -> None:
    from taskctl.policy.actions import action_to_offset, continuous_offsets

    a = np.array([[1.0, -1.0], [0.5, -0.1], [2.0, 0.0]])
    lin, quad = continuous_offsets(a, 5e-3), continuous_offsets(a, 5e-3, "quadratic")
    assert np.allclose(lin, [[5e-3, -5e-3], [2.5e-3, -0.5e-3], [5e-3, 0.0]])
    assert np.allclose(quad, [[5e-3, -5e-3], [1.25e-3, -0.05e-3], [5e-3, 0.0]])  # same reach, signs kept
    env = TouchGridEnv(touch_grid(), action_mode="continuous", curve="quadratic")
    assert env.action_to_offset(np.array([0.2, -0.2])) == pytest.approx((0.2e-3, -0.2e-3))
    assert action_to_offset([0.2, -0.2], "continuous", 5e-3) == pytest.approx((1e-3, -1e-3))
    with pytest.raises(ValueError, match="curve"):
        continuous_offsets(a, 5e-3, "cubic")
    with pytest.raises(ValueError, match="curve"):
        TouchGridEnv(touch_grid(), curve="cubic")


def test_a_quadratic_policy_moves_the_same_in_training_and_when_loaded(tmp_path: Path) -> None:
    import dataclasses
    import json

    from taskctl.policy.weights import load_policy
    from taskctl.training.evaluate import SB3Predictor
    from taskctl.training.rl import train
    from taskctl.training.rl_config import EnvParams, TrainConfig

    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    cfg = TrainConfig(algo="ppo", grid=grid_path, out=tmp_path / "ppo", total_timesteps=128, eval_every=128,
                      net_arch=(16,), features_dim=32, env=EnvParams(action_curve="quadratic", travel=0.05))
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    res = train(cfg, progress=False)
    manifest = json.loads((res.out_dir / "manifest.json").read_text())
    assert manifest["action"]["curve"] == "quadratic" and manifest["config"]["env"]["travel"] == 0.05
    pol = load_policy(res.out_dir)
    rec = TouchRecord(touch_grid())
    obs = [rec.observe(np.array([x, 0.0])) for x in (-2e-3, 3e-4, 2e-3)]
    batch = {"image": np.stack([o[0] for o in obs]), "wrench": np.stack([o[1] for o in obs])}
    trained = SB3Predictor(res.model, cfg.env.max_step, curve="quadratic").predict_batch(batch)
    assert np.allclose(pol.predict_batch(batch), trained, atol=1e-7)
    assert np.allclose(pol.predict_batch(batch), pol.max_step * np.sign(a := pol.actions_batch(batch)) * a * a)
    manifest["action"]["curve"] = "cubic"
    (res.out_dir / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="action.curve"):
        load_policy(res.out_dir)


def test_the_fine01_table_puts_several_lattice_points_within_the_play() -> None:
    t = discrete_offsets("fine01")
    assert len(t) == 16 and min(abs(dx) + abs(dy) for dx, dy in t) == pytest.approx(1e-4)
    env = TouchGridEnv(touch_grid(), action_mode="discrete", table="fine01")
    assert env.action_space.n == 16 and env.action_to_offset(1) == (0.0001, 0.0)
    # any hole has at least 4 points of a 0.1 mm lattice within 0.15 mm (one or two for 0.2 mm)
    rng = np.random.default_rng(0)
    for _ in range(50):
        h = rng.uniform(0, 1e-4, 2)
        pts = [(i * 1e-4, j * 1e-4) for i in range(-3, 4) for j in range(-3, 4)]
        assert sum(math.dist(p, h) <= 1.5e-4 for p in pts) >= 4
    with pytest.raises(ValueError, match="table must be one of"):
        TouchGridEnv(touch_grid(), table="paper")


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_a_feeling_policy_exports_and_loads_as_data_and_acts_as_trained(tmp_path: Path, algo: str) -> None:
    from taskctl.policy.weights import load_policy
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig

    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    cfg = TrainConfig(algo=algo, grid=grid_path, out=tmp_path / algo, total_timesteps=256, eval_every=256,
                      net_arch=(16,), features_dim=32)
    if algo == "ppo":
        import dataclasses

        cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    res = train(cfg, progress=False)
    pol = load_policy(res.out_dir)
    assert pol.wrench_dim == 6 and pol.touch == {"lift": 3e-4, "press_force": 3.0, "rest_time": 0.06}
    rec = TouchRecord(touch_grid())
    obs = [rec.observe(np.array([x, 0.0])) for x in (-2e-3, 3e-4, 2e-3)]
    batch = {"image": np.stack([o[0] for o in obs]), "wrench": np.stack([o[1] for o in obs])}
    sb3, _ = res.model.predict(batch, deterministic=True)
    mine = pol.actions_batch(batch)
    if algo == "dqn":
        assert np.array_equal(mine, sb3) and pol.offsets.shape == (12, 2)
    else:
        assert np.allclose(mine, np.clip(sb3, -1, 1), atol=1e-5)
    with pytest.raises(ModelError, match="reads the wrench"):
        pol.predict(batch["image"][0])


def test_the_env_replays_one_of_several_cells_records_per_episode() -> None:
    a, b = touch_grid(hole=(0.0, 0.0)), touch_grid(hole=(2e-4, 0.0))
    env = TouchGridEnv([a, b], action_mode="continuous", jitter_px=1)
    holes = set()
    for ep in range(12):
        env.reset(seed=ep)
        holes.add(round(float(env.record.hole[0]) * 1e4))
    assert holes == {0, 2}  # both cells' records come up
    env.reset(seed=0, options={"record": 1, "start": (2e-4 + 3e-4, 0.0)})
    _, reward, terminated, _, _ = env.step(np.array([-3e-4 / 0.005, 0.0]))
    assert terminated and reward == 1.0  # the second cell's hole, not the first's


def test_train_config_takes_more_cells_and_a_held_out_cell(tmp_path: Path) -> None:
    from taskctl.core import config
    from taskctl.training.rl_config import TrainConfig

    (tmp_path / "t.yaml").write_text("algo: ppo\nout: o\ngrid: a.npz\nmore_grids: [b.npz, c.npz]\neval_grid: d.npz\n"
                                     "env:\n  near_radius_mm: 3\n  near_starts: 0.5\n")
    c = config.load(TrainConfig, tmp_path / "t.yaml", [])
    assert c.more_grids == (Path("b.npz"), Path("c.npz")) and c.eval_grid == Path("d.npz")
    assert c.env.near_radius == pytest.approx(0.003) and c.env.near_starts == 0.5


def test_an_episodes_view_is_turned_by_one_angle_within_rotate() -> None:
    img = np.zeros((9, 9, 3), np.uint8)
    img[4, 7] = 200  # 3 px right of the centre
    assert np.array_equal(rotate_image(img, 0.0), img)
    turned = rotate_image(img, math.pi / 2)  # +90 deg: x -> y (image rows grow downwards)
    assert turned[7, 4, 0] == 200 and turned[4, 7, 0] == 0
    g = touch_grid()
    env = TouchGridEnv(g, action_mode="continuous", rotate=math.radians(3))
    angles = set()
    for ep in range(6):
        obs, _ = env.reset(seed=ep)
        a = env._angle
        assert abs(a) <= math.radians(3) + 1e-12
        angles.add(round(a, 6))
        obs2, *_ = env.step(np.zeros(2, np.float32))  # a step of zero: the same node, the same turn
        assert np.array_equal(obs["image"], obs2["image"])
    assert len(angles) == 6
    with pytest.raises(ValueError, match="rotate"):
        TouchGridEnv(g, rotate=1.0)


def test_dqn_n_steps_on_a_touch_record_train_through_the_dict_buffer(tmp_path: Path) -> None:
    import dataclasses

    from taskctl.training.nstep import NStepDictReplayBuffer
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig

    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    cfg = TrainConfig(algo="dqn", grid=grid_path, out=tmp_path / "dqn", total_timesteps=256, eval_every=256,
                      net_arch=(16,), features_dim=32)
    cfg = dataclasses.replace(cfg, dqn=dataclasses.replace(cfg.dqn, n_steps=3, learning_starts=32, buffer_size=500))
    res = train(cfg, progress=False)
    buf = res.model.replay_buffer
    assert isinstance(buf, NStepDictReplayBuffer) and buf.n_steps == 3 and buf.gamma == cfg.dqn.gamma
    assert res.model.n_steps == 1  # SB3's own n-step set-up (arrays only) stays off
    assert res.history and (res.out_dir / "manifest.json").is_file()


def test_evaluate_touch_with_the_step_schedule_scores_the_policy_as_align_moves_it() -> None:
    """A policy that always steps 1 mm against the push swings about a hole 0.5 mm away for
    ever; through Align's schedule (each reversal halves its later steps) its second step lands."""
    g = touch_grid()

    class Overshoot:
        def predict_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
            f = obs["wrench"][:, :2] * 10.0
            return -f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-9) * 1e-3

    starts = [(5e-4, 0.0), (0.0, -5e-4)]
    plain = evaluate_touch(Overshoot(), g, starts=starts, max_steps=10)
    assert plain["success_rate"] == 0.0 and plain["n_timeout"] == 2
    deployed = evaluate_touch(Overshoot(), g, starts=starts, max_steps=10, step_decay=0.5, step_min_gain=0.3)
    assert deployed["success_rate"] == 1.0 and deployed["mean_steps"] == 2.0
    from taskctl.core import config
    from taskctl.training.rl_config import TrainConfig

    repo = Path(__file__).resolve().parents[2]
    with pytest.raises(config.ConfigError, match="eval_step_decay"):
        config.load(TrainConfig, repo / "configs" / "train" / "ppo_touch.yaml", ["env.eval_step_decay=1.5"])


def test_eval_align_offline_scores_a_feeling_policy_through_aligns_step_schedule(tmp_path: Path,
                                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """`taskctl eval align --offline --set Align.step_decay=...` on a touch record: the same
    figures as the exact evaluation through that schedule, from the same held-out starts; a
    parameter the offline env does not replay, or a schedule on the paper's grid, one line."""
    import json

    import torch

    from taskctl.cli import main
    from taskctl.policy.weights import load_policy
    from taskctl.training.rl import train
    from taskctl.training.rl_config import TrainConfig

    torch.set_num_threads(1)
    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    res = train(TrainConfig(algo="ppo", grid=grid_path, out=tmp_path / "ppo", total_timesteps=64, eval_every=64,
                            net_arch=(16,), features_dim=32), progress=False)
    pol, g = load_policy(res.out_dir), load_grid(grid_path)
    for sched in ([], ["--set", "Align.step_decay=0.5", "--set", "Align.step_min_gain=0.25"]):
        out = tmp_path / f"off{len(sched)}.json"
        assert main(["eval", "align", "--method", "ppo", "--policy", str(res.out_dir), "--offline", "--grid",
                     str(grid_path), "--starts", "30", "--seed", "4", *sched, "--json", str(out)]) == 0
        got = json.loads(out.read_text())
        decay, floor = (0.5, 0.25) if sched else (1.0, 0.125)
        want = evaluate_touch(pol, g, starts=touch_starts(g, 30, 4), step_decay=decay, step_min_gain=floor)
        assert (got["step_decay"], got["step_min_gain"]) == (decay, floor)
        assert got["success_rate"] == want["success_rate"] and got["mean_steps"] == want["mean_steps"]
        assert got["offline"]["n_timeout"] == want["n_timeout"]
    capsys.readouterr()
    assert main(["eval", "align", "--method", "ppo", "--policy", str(res.out_dir), "--offline", "--grid",
                 str(grid_path), "--set", "Align.micro_radius_mm=2"]) == 2
    err = capsys.readouterr().err
    assert "Align.micro_radius_mm acts in the physics sim only" in err and "Traceback" not in err
    assert main(["eval", "align", "--method", "ppo", "--policy", str(res.out_dir), "--offline", "--grid",
                 str(grid_path), "--set", "Align.step_decay=1.5"]) == 2
    assert "step_decay" in capsys.readouterr().err
    assert main(["eval", "align", "--method", "ppo", "--policy", str(res.out_dir), "--offline", "--grid",
                 str(grid_path), "--set", "Align.avoid_revisits=true"]) == 2
    err = capsys.readouterr().err
    assert "avoid_revisits" in err and "ppo policy" in err and "Traceback" not in err


def test_a_step_history_env_shows_the_last_step_it_moved_after_the_wrench() -> None:
    from taskctl.policy.observation import HISTORY_SCALE, history_features

    g = touch_grid()
    plain, hist = TouchGridEnv(g, action_mode="continuous"), TouchGridEnv(g, action_mode="continuous", history=True)
    assert hist.observation_space["wrench"].shape == (8,) and plain.observation_space["wrench"].shape == (6,)
    o0, _ = hist.reset(seed=0, options={"start": (3.0e-3, 0.5e-3)})
    p0, _ = plain.reset(seed=0, options={"start": (3.0e-3, 0.5e-3)})
    assert np.array_equal(o0["wrench"][:6], p0["wrench"]) and np.array_equal(o0["wrench"][6:], [0.0, 0.0])
    o1, *_ = hist.step(np.array([-0.2, 0.1], np.float32))  # 1 mm in -x, 0.5 mm in +y
    assert o1["wrench"][6:] == pytest.approx([-1e-3 / HISTORY_SCALE, 0.5e-3 / HISTORY_SCALE])
    o2, _ = hist.reset(seed=1, options={"start": (3.0e-3, 0.5e-3)})
    assert np.array_equal(o2["wrench"][6:], [0.0, 0.0])  # a new episode has no last step
    assert np.array_equal(history_features((1.0, -1.0)), [1.0, -1.0])  # clipped
    with pytest.raises(ValueError, match="finite"):
        history_features((math.nan, 0.0))


def test_evaluate_touch_feeds_a_history_policy_each_episodes_own_last_step() -> None:
    """An oracle that steps 1 mm towards the hole only after a first 0.5 mm step: it reads its
    last step (zeros before the first) from the history, as the env shows it."""
    g = touch_grid()
    seen: list[np.ndarray] = []

    class Oracle:
        def predict_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
            w = obs["wrench"]
            assert w.shape[1] == 8
            seen.append(w[:, 6:].copy())
            away = w[:, :2] / np.maximum(np.linalg.norm(w[:, :2], axis=1, keepdims=True), 1e-9)
            first = np.all(w[:, 6:] == 0.0, axis=1, keepdims=True)
            d = np.linalg.norm(w[:, :2] * 10.0, axis=1, keepdims=True)  # N (the wrench's scale is 10 N)
            step = np.where(first, 5e-4, np.minimum(1e-3, d))
            return -away * step

    starts = np.array([[2.0e-3, 0.0], [-2.0e-3, 1.0e-3]])
    evaluate_touch(Oracle(), g, starts=starts, max_steps=3, history=True)
    assert np.array_equal(seen[0], np.zeros((2, 2)))
    assert np.all(np.abs(np.linalg.norm(seen[1], axis=1) - 0.5e-3 / 5e-3) < 1e-6)  # each its own first step


def test_a_history_policy_trains_exports_and_loads_and_acts_as_trained(tmp_path: Path) -> None:
    import dataclasses
    import json

    from taskctl.policy.weights import load_policy
    from taskctl.training.evaluate import SB3Predictor
    from taskctl.training.rl import train
    from taskctl.training.rl_config import EnvParams, TrainConfig

    grid_path = save_grid(tmp_path / "g.npz", touch_grid())
    cfg = TrainConfig(algo="ppo", grid=grid_path, out=tmp_path / "ppo", total_timesteps=128, eval_every=128,
                      net_arch=(16,), features_dim=32, env=EnvParams(history=True))
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, n_envs=2, n_steps=64, batch_size=64, n_epochs=1))
    res = train(cfg, progress=False)
    manifest = json.loads((res.out_dir / "manifest.json").read_text())
    assert manifest["obs_wrench"]["history"] == "last_step" and manifest["architecture"]["wrench_dim"] == 8
    pol = load_policy(res.out_dir)
    assert pol.history and pol.wrench_dim == 8
    rec = TouchRecord(touch_grid())
    obs = [rec.observe(np.array([x, 0.0])) for x in (-2e-3, 3e-4, 2e-3)]
    hist = np.array([[0.0, 0.0], [-0.3, 0.1], [1.0, -1.0]], np.float32)
    batch = {"image": np.stack([o[0] for o in obs]),
             "wrench": np.concatenate([np.stack([o[1] for o in obs]), hist], axis=1)}
    trained = SB3Predictor(res.model, cfg.env.max_step).predict_batch(batch)
    assert np.allclose(pol.predict_batch(batch), trained, atol=1e-7)
    with pytest.raises(ModelError, match=r"\(8,\)"):
        pol.predict({"image": batch["image"][0], "wrench": batch["wrench"][0, :6]})
    for key, value, match in (("history", "last_two", "obs_wrench.history"), ("history", None, "architecture.wrench_dim")):
        bad = json.loads(json.dumps(manifest))
        if value is None:
            del bad["obs_wrench"][key]
        else:
            bad["obs_wrench"][key] = value
        (res.out_dir / "manifest.json").write_text(json.dumps(bad))
        with pytest.raises(ModelError, match=match):
            load_policy(res.out_dir)
