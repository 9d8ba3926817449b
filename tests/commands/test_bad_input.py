"""Bad input everywhere a user gives it: each is one line on stderr, exit 2, no traceback,
and no output file written (not even partly).

The run-time cases (model files, fault settings) run on the kinematic backend, so each
fails in well under a second; the loaders they reach are the ones the pybullet run uses.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from taskctl.cli import main
from tests.paths import CONFIGS

RUN = str(CONFIGS / "gear_assembly.yaml")
KIN = CONFIGS / "kinematic_smoke.yaml"


def _write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def _run_cfg(tmp: Path, text: str) -> list[str]:
    return ["run", str(_write(tmp, "run.yaml", text)), "--quiet"]


def _kin_run(tmp: Path, extra: str = "", task: str | None = None) -> list[str]:
    """A kinematic run config (in tmp) with ``extra`` YAML and optionally its own task tree."""
    task_line = "task: task.yaml" if task is not None else f"task: {CONFIGS / 'tasks' / 'kinematic_smoke.yaml'}"
    if task is not None:
        _write(tmp, "task.yaml", task)
    backend = "" if extra.startswith("backend:") else "backend: {type: kinematic}\n"  # a key once: duplicates are refused
    text = f"{task_line}\nmax_sim_time: 5\n{backend}{extra}"
    return ["run", str(_write(tmp, "kin.yaml", text)), "--quiet"]


def _leaf_task(leaf: str) -> str:
    return f"tree:\n  sequence: T\n  children:\n    - {leaf}\n"


def _detector_dir(tmp: Path, manifest: object | None, weights: bytes | None, sha_of_weights: bool = True) -> Path:
    d = tmp / "det"
    d.mkdir()
    if weights is not None:
        (d / "weights.safetensors").write_bytes(weights)
    if manifest is not None:
        if isinstance(manifest, dict) and sha_of_weights and weights is not None:
            manifest = {**manifest, "sha256": hashlib.sha256(weights).hexdigest()}
        (d / "manifest.json").write_text(manifest if isinstance(manifest, str) else json.dumps(manifest))
    return d


def _shipped_detector_manifest() -> dict[str, object]:
    return json.loads((CONFIGS.parent / "taskctl/models/detector/manifest.json").read_text())


def _policy_dir(tmp: Path, mutate: Callable[[dict[str, object]], None] | None = None,
                weights: bytes | None = None) -> Path:
    src = CONFIGS.parent / "taskctl/models/policies/ppo"
    d = tmp / "pol"
    d.mkdir()
    m = json.loads((src / "manifest.json").read_text())
    data = (src / "policy.safetensors").read_bytes() if weights is None else weights
    (d / "policy.safetensors").write_bytes(data)
    if mutate is not None:
        mutate(m)
    (d / "manifest.json").write_text(json.dumps(m))
    return d


def _npz(tmp: Path, **arrays: np.ndarray) -> Path:
    p = tmp / "grid.npz"
    np.savez(p, **arrays)  # type: ignore[arg-type]
    return p


# Each case: (id, builder(tmp) -> argv, substring the one line must contain)
CASES: list[tuple[str, Callable[[Path], list[str]], str]] = [
    # -- run configs ---------------------------------------------------------------------
    ("run-malformed-yaml", lambda t: _run_cfg(t, "task: [unclosed\n"), "malformed YAML"),
    ("run-empty", lambda t: _run_cfg(t, ""), "file is empty"),
    ("run-list-top", lambda t: _run_cfg(t, "- a\n- b\n"), "expected a mapping"),
    ("run-unknown-key", lambda t: _run_cfg(t, f"base: {RUN}\nspeeed: 3\n"), "speeed: unknown key"),
    ("run-wrong-type", lambda t: _run_cfg(t, f"base: {RUN}\nseed: three\n"), "seed: expected an integer"),
    ("run-nan", lambda t: _run_cfg(t, f"base: {RUN}\nmax_sim_time: .nan\n"), "expected a finite number"),
    ("run-inf", lambda t: _run_cfg(t, f"base: {RUN}\nmax_sim_time: .inf\n"), "expected a finite number"),
    ("run-negative-speed", lambda t: _run_cfg(t, f"base: {RUN}\nmotion: {{speed_scale: -0.5}}\n"),
     "motion.speed_scale: must be > 0"),
    ("run-task-missing", lambda t: _run_cfg(t, "task: nowhere.yaml\n"), "not found"),
    ("run-base-missing", lambda t: _run_cfg(t, "base: nowhere.yaml\n"), "base: 'nowhere.yaml' not found"),
    ("run-base-cycle", lambda t: _run_cfg(t, "base: run.yaml\n"), "includes itself"),
    ("run-missing-file", lambda t: ["run", str(t / "missing.yaml")], "file not found"),
    ("run-backend-unknown", lambda t: _run_cfg(t, f"base: {RUN}\nbackend: {{type: gazebo}}\n"), "unknown backend 'gazebo'"),
    ("kin-backend-unknown-key", lambda t: _kin_run(t, "backend: {type: kinematic, stiffnes: 3}\n"),
     "backend.stiffnes: unknown key"),
    # -- safety and faults sections --------------------------------------------------------
    ("safety-negative-force", lambda t: _run_cfg(t, f"base: {RUN}\nsafety: {{force_limit: -30}}\n"),
     "safety.force_limit: must be > 0"),
    ("safety-box-inverted", lambda t: _run_cfg(t, f"base: {RUN}\nsafety: {{workspace_min: [1, 0, 0]}}\n"),
     "workspace_min"),
    ("faults-unknown", lambda t: _run_cfg(t, f"base: {RUN}\nfaults: {{gremlins: {{}}}}\n"), "faults.gremlins: unknown key"),
    ("faults-bad-mode", lambda t: _run_cfg(t, f"base: {RUN}\nfaults: {{wrench: {{mode: smoke}}}}\n"),
     "'smoke' is not allowed"),
    ("faults-negative-duration", lambda t: _run_cfg(t, f"base: {RUN}\nfaults: {{wrench: {{duration: -1}}}}\n"),
     "duration: must be >= 0"),
    ("faults-unknown-node", lambda t: _kin_run(t, "faults: {wrench: {at: Nowhere}}\n"), "no tree node is named 'Nowhere'"),
    ("faults-grasp-on-kinematic", lambda t: _kin_run(t, "faults: {grasp: {offset_mm: [0, 1]}}\n"),
     "cannot move the held part"),
    # -- task files ------------------------------------------------------------------------
    ("task-unknown-behaviour", lambda t: _kin_run(t, task=_leaf_task("Teleport: {}")), "unknown behaviour 'Teleport'"),
    ("task-no-tree", lambda t: _kin_run(t, task="root: {}\n"), "needs the key 'tree'"),
    ("task-negative-force", lambda t: _kin_run(t, task=_leaf_task("Grasp: {force: -20}")), "force: must be > 0"),
    ("task-decorator-no-child", lambda t: _kin_run(t, task="tree:\n  retry: {attempts: 2}\n"), "needs exactly one child"),
    ("task-bad-set", lambda t: [*_kin_run(t), "--set", "Grasp"], "expected key=value"),
    # -- model files (loaded in setup: one line, exit 2) --------------------------------------
    ("detector-missing", lambda t: _kin_run(t, task=_leaf_task(f"Detect: {{weights: {t / 'nodet'}}}")),
     "detector manifest missing"),
    ("detector-corrupt-manifest", lambda t: _kin_run(t, task=_leaf_task(
        f"Detect: {{weights: {_detector_dir(t, '{not json', b'x')}}}")), "corrupt manifest"),
    ("detector-sha-mismatch", lambda t: _kin_run(t, task=_leaf_task(
        f"Detect: {{weights: {_detector_dir(t, {**_shipped_detector_manifest(), 'sha256': '0' * 64}, b'abc', False)}}}")),
     "does not match the manifest"),
    ("detector-corrupt-weights", lambda t: _kin_run(t, task=_leaf_task(
        f"Detect: {{weights: {_detector_dir(t, _shipped_detector_manifest(), b'garbage' * 10)}}}")),
     "not a valid safetensors file"),
    ("policy-missing", lambda t: _kin_run(t, task=_leaf_task(f"Align: {{policy: {t / 'nopol'}}}")),
     "policy manifest not found"),
    ("policy-sha-mismatch", lambda t: _kin_run(t, task=_leaf_task(
        f"Align: {{policy: {_policy_dir(t, weights=b'not the weights')}}}")), "does not match the manifest"),
    ("policy-wrong-algo", lambda t: _kin_run(t, task=_leaf_task(
        f"Align: {{policy: {_policy_dir(t, lambda m: m.update(algo='a2c'))}}}")), "is not one of 'ppo', 'dqn'"),
    ("policy-sb3-zip", lambda t: _kin_run(t, task=_leaf_task(
        f"Align: {{policy: {_write(t, 'model.zip', 'PK')}}}")), "refusing to load a .zip file"),
    # -- CLI arguments of the other verbs -------------------------------------------------------
    ("cli-seed-not-int", lambda t: ["run", RUN, "--seed", "abc"], "invalid int value"),
    ("cli-negative-starts", lambda t: ["eval", "align", "--method", "spiral", "--starts", "-3",
                                       "--json", str(t / "out.json")], "--starts must be >= 1"),
    ("cli-zero-seeds", lambda t: ["eval", "faults", "--json", str(t / "out.json"), "--seeds", "0"],
     "--seeds must be >= 1"),
    ("cli-unknown-fault", lambda t: ["eval", "faults", "--json", str(t / "out.json"), "--only", "gremlins"],
     "--only 'gremlins'"),
    ("cli-synth-zero-count", lambda t: ["synth", "--out", str(t / "out"), "--count", "0"], "--count 0: must be >= 1"),
    ("cli-detector-eval-zero", lambda t: ["eval", "detector", "--scenes", "0", "--json", str(t / "out.json")],
     "must be >= 1"),
    ("cli-view-missing-log", lambda t: ["view", str(t / "nolog.jsonl")], "nolog.jsonl"),
    ("cli-tree-nothing", lambda t: ["tree"], "give a task file"),
    # -- train and sample configs, grid files ----------------------------------------------------
    ("train-unknown-key", lambda t: ["train", "ppo", "--config", str(_write(t, "ppo.yaml", "algo: ppo\nlearnin_rate: 1\n")),
                                     "--out", str(t / "out")], "learnin_rate: unknown key"),
    ("train-negative-steps", lambda t: ["train", "ppo", "--steps", "-5", "--out", str(t / "out")],
     "total_timesteps: must be > 0"),
    ("train-algo-mismatch", lambda t: ["train", "ppo", "--config", str(CONFIGS / "train" / "dqn.yaml"),
                                       "--out", str(t / "out")], "algo is 'dqn'"),
    ("train-grid-missing", lambda t: ["train", "ppo", "--set", f"grid={t / 'none.npz'}", "--out", str(t / "out"),
                                      "--no-progress"], "grid file not found"),
    ("train-grid-wrong-shape", lambda t: ["train", "ppo", "--set", f"grid={_npz(t, images=np.zeros((2, 2)))}",
                                          "--out", str(t / "out"), "--no-progress"], "grid.npz"),
    ("train-detector-negative-epochs", lambda t: ["train", "detector", "--set", "epochs=-1", "--set",
                                                  f"out={t / 'out'}"], "epochs: must be > 0"),
    ("sample-unknown-key", lambda t: ["sample", "--config", str(_write(t, "s.yaml", "gridd: 1\n")),
                                      "--out", str(t / "out.npz")], "gridd: unknown key"),
    ("offline-grid-wrong-shape", lambda t: ["eval", "align", "--method", "ppo", "--starts", "1", "--offline",
                                            "--grid", str(_npz(t, images=np.zeros(3))), "--json", str(t / "out.json")],
     "grid.npz"),
]


def test_enough_distinct_cases() -> None:
    assert len({c[0] for c in CASES}) == len(CASES) >= 30


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line(case: tuple[str, Callable[[Path], list[str]], str], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    _, build, needle = case
    argv = build(tmp_path)
    outputs = [tmp_path / "out.json", tmp_path / "summary.json", tmp_path / "out", tmp_path / "out.npz"]
    if argv[0] == "run":
        argv += ["--summary", str(tmp_path / "summary.json"), "--log", str(tmp_path / "ticks.jsonl")]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors exit through SystemExit
        code = exc.code  # type: ignore[assignment]
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert needle in err, err
    for out in outputs:
        assert not out.exists(), f"{out} was written"
    assert not list(tmp_path.glob("**/*.tmp")), "a temporary output file was left behind"
