"""``taskctl train ppo|dqn`` end to end through taskctl.cli.main on a tiny grid."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from taskctl import cli
from taskctl.commands.train import TRAINERS

REPO = Path(__file__).resolve().parents[2]
FAST = ["--set", "ppo.n_envs=2", "--set", "ppo.n_steps=32", "--set", "ppo.batch_size=32",
        "--set", "ppo.n_epochs=1", "--no-progress"]


@pytest.fixture(autouse=True)
def _only_train_verb(monkeypatch: pytest.MonkeyPatch) -> None:
    # Build the CLI with this verb alone, so the test does not depend on other verbs' imports.
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("taskctl.commands.train",))


def test_train_ppo_end_to_end(small_grid_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ppo"
    rc = cli.main(["train", "ppo", "--config", str(REPO / "configs/train/ppo.yaml"), "--steps", "64",
                   "--set", f"grid={small_grid_file}", "--out", str(out), *FAST])
    assert rc == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["algo"] == "ppo" and manifest["train"]["steps"] == 64
    assert manifest["config"]["ppo"]["n_envs"] == 2 and manifest["config"]["out"] == str(out)
    assert (out / "policy.safetensors").is_file()
    text = capsys.readouterr().out
    assert "best @" in text and "SR" in text and str(out / "manifest.json") in text


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--set", "grid=/nonexistent/grid.npz"], "grid file not found"),
        (["--set", "ppo.learning_rat=1e-3"], "ppo.learning_rat: unknown key"),
        (["--set", "algo=dqn"], "algo is 'dqn' but the command is `taskctl train ppo`"),
        (["--set", "ppo.batch_size=4096"], "exceeds n_envs * n_steps"),
    ],
)
def test_train_errors_are_one_line(
    small_grid_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    rc = cli.main(["train", "ppo", "--config", str(REPO / "configs/train/ppo.yaml"), "--steps", "64",
                   "--set", f"grid={small_grid_file}", "--out", str(tmp_path / "x"), *FAST, *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and "\n" not in err


def test_trainer_table_and_shipped_configs() -> None:
    from taskctl.core import config as cfg
    from taskctl.training.rl_config import TrainConfig

    assert set(TRAINERS) >= {"ppo", "dqn"}
    for algo in ("ppo", "dqn"):
        conf = cfg.load(TrainConfig, REPO / "configs" / "train" / f"{algo}.yaml")
        assert conf.algo == algo and conf.grid == Path("data/grid.npz")
        assert conf.out == Path(f"taskctl/models/policies/{algo}")
        assert conf.env.max_step == pytest.approx(0.005) and conf.env.max_steps == 30
    ppo = cfg.load(TrainConfig, REPO / "configs/train/ppo.yaml").ppo
    assert (ppo.n_envs, ppo.n_steps, ppo.batch_size, ppo.n_epochs, ppo.ent_coef, ppo.log_std_init) == (8, 128, 128, 10, 0.0, -1.0)
    dqn = cfg.load(TrainConfig, REPO / "configs/train/dqn.yaml").dqn
    assert (dqn.buffer_size, dqn.learning_starts, dqn.exploration_fraction, dqn.target_update_interval) == (50_000, 1000, 0.3, 1000)
    assert dqn.learning_rate == pytest.approx(1e-4)


@pytest.mark.parametrize("name, wrench_dim", [("ppo_touch", 6), ("dqn_touch", 6), ("ppo_touch_history", 8)])
def test_a_shipped_feeling_policy_is_its_configs_run(name: str, wrench_dim: int) -> None:
    """The shipped feeling policies: each manifest's config is its config file's (but ``out``,
    where the run wrote it), its weights' checksum holds, and it loads as a feeling policy."""
    import json

    from taskctl.core import config as cfg
    from taskctl.core.io import sha256_file
    from taskctl.policy.weights import load_policy
    from taskctl.training.rl_config import TrainConfig

    folder = REPO / "taskctl" / "models" / "policies" / name
    manifest = json.loads((folder / "manifest.json").read_text())
    conf = cfg.load(TrainConfig, REPO / "configs" / "train" / f"{name}.yaml")
    assert conf.out == Path(f"taskctl/models/policies/{name}")
    ran = cfg.build(TrainConfig, {**manifest["config"], "out": str(conf.out)})
    assert ran == conf
    assert manifest["weights"]["sha256"] == sha256_file(folder / "policy.safetensors")
    pol = load_policy(folder)
    assert pol.algo == conf.algo and pol.wrench_dim == wrench_dim and pol.history == (wrench_dim == 8)


def test_unknown_trainer_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["train", "yolo"])
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_every_touch_record_a_shipped_config_trains_on_has_a_make_recipe() -> None:
    """The feeling policies' records are reproducible: each grid a `*_touch*.yaml` names comes
    from `taskctl sample --config configs/sample_touch.yaml` through the Makefile (dry run)."""
    import shutil
    import subprocess

    from taskctl.core import config as cfg
    from taskctl.training.rl_config import TrainConfig

    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    grids: set[Path] = set()
    for path in sorted((REPO / "configs" / "train").glob("*_touch*.yaml")):
        conf = cfg.load(TrainConfig, path)
        grids |= {conf.grid, *conf.more_grids, *([conf.eval_grid] if conf.eval_grid else [])}
    assert Path("data/touch_grid_v9.npz") in grids  # the view cells are among them
    for grid in sorted(grids):
        out = subprocess.run(["make", "--no-print-directory", "-n", "-B", str(grid)], cwd=REPO, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, f"{grid}: {out.stderr.strip()}"
        recipe = next((line for line in out.stdout.splitlines() if "taskctl sample" in line), out.stdout)
        seed = grid.stem.rsplit("_", 1)[1].lstrip("abcdefghijklmnopqrstuvwxyz")  # s0, v9, mj0 -> the scene seed
        assert f"taskctl sample --config configs/sample_touch.yaml --seed {seed} --out {grid}" in recipe, recipe


def test_the_step_history_config_is_the_shipped_feeling_ppos_but_for_its_three_changes() -> None:
    """configs/train/ppo_touch_history.yaml: the same records, seed and PPO settings as
    ppo_touch.yaml; only the history, the travel term and the curve (and its out folder) differ."""
    import dataclasses

    from taskctl.core import config as cfg
    from taskctl.training.rl_config import TrainConfig

    base = cfg.load(TrainConfig, REPO / "configs/train/ppo_touch.yaml")
    hist = cfg.load(TrainConfig, REPO / "configs/train/ppo_touch_history.yaml")
    assert (hist.env.history, hist.env.travel, hist.env.action_curve) == (True, 0.02, "quadratic")
    assert not base.env.history
    same_env = dataclasses.replace(hist.env, history=False, travel=0.0, action_curve="linear")
    assert dataclasses.replace(hist, env=same_env, out=base.out) == base
