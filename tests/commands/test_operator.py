"""What an operator sees (issue 15), on the real cell: the compact console of `make run`, the
run folder, the provenance, the pages of a safety stop and of a recovery (in headless
Chromium), and every example the help and the error messages give, executed."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shlex
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from taskctl.cli import build_parser, main
from tests.paths import CONFIGS

REPO = CONFIGS.parent
CHROMIUM = Path("/usr/bin/chromium")
MAKE_RUN = "taskctl run configs/gear_assembly.yaml --out runs/last"  # the first example of `taskctl run --help`


def cli(args: list[str]) -> tuple[int, str]:
    """Run the CLI in-process; (exit code, stdout + stderr)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        rc = main([str(REPO / a) if a.startswith("configs/") else a for a in args])
    return rc, buf.getvalue()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    d = tmp_path_factory.mktemp("operator")
    old = Path.cwd()
    os.chdir(d)
    try:
        yield d
    finally:
        os.chdir(old)


@pytest.fixture(scope="module")
def make_run(workdir: Path) -> tuple[int, str]:
    return cli(shlex.split(MAKE_RUN)[1:])


@pytest.mark.slow
def test_make_run_is_compact_and_writes_the_run_folder(make_run: tuple[int, str], workdir: Path) -> None:
    rc, out = make_run
    lines = out.splitlines()
    assert rc == 0 and len(lines) <= 58, f"{len(lines)} lines: `make run` must stay at about 60"
    grasp = [line for line in lines if line.startswith("t=") and " Grasp RUNNING -> SUCCESS  holding the gear" in line]
    assert grasp and re.fullmatch(r"t=\d+\.\d{3} Grasp RUNNING -> SUCCESS  holding the gear, finger width \d+\.\d mm",
                                  grasp[0]), grasp
    assert sum(line.startswith("t=") for line in lines) >= 10
    assert any(line.startswith("status: ✓ SUCCESS  ✕ FAILURE") for line in lines), "the legend"
    assert lines[-1] == "wrote runs/last/summary.json, runs/last/ticks.jsonl, runs/last/run.html"
    run = workdir / "runs" / "last"
    summary = json.loads((run / "summary.json").read_text())
    grasp_end = float(grasp[0].split()[0][2:])
    assert summary["status"] == "SUCCESS" and summary["stages"][0]["end_s"] == grasp_end  # the console's time
    prov = summary["provenance"]
    config = REPO / "configs" / "gear_assembly.yaml"
    assert prov["config"] == {"path": str(config), "sha256": hashlib.sha256(config.read_bytes()).hexdigest()}
    assert [m["method"] for m in prov["methods"]] == ["ppo", "spiral"]
    manifest = json.loads((REPO / "taskctl/models/policies/ppo_touch/manifest.json").read_text())
    ppo = next(m for m in prov["models"] if m["folder"] == "models/policies/ppo_touch")  # the task file's policy
    assert ppo["sha256"] == manifest["weights"]["sha256"]
    # what ran, from the nodes as they were set up: the policy loaded, its checked weights, the decoding
    assert prov["methods"][0] | {"path": None} == {
        "path": None, "method": "ppo", "policy": "models/policies/ppo_touch", "algo": "ppo",
        "weights_sha256": manifest["weights"]["sha256"],
        "decoding": {"schedule": manifest["decoding"]["schedule"], "revisits": False}}
    assert prov["methods"][1]["decoding"] == {"schedule": None, "revisits": False}
    # the world of the system that was built: the default cell is the realistic one
    assert prov["world"] == {"backend": "pybullet", "system": "PybulletSystem", "world": "realistic",
                             "scene_seed": 0}
    assert summary["world"]["world"] == "realistic" and prov["code"]["version"]
    head = json.loads((run / "ticks.jsonl").read_text().split("\n", 1)[0])
    # the log's start line is written before the tree's setup: the same record but the built nodes'
    assert {k: v for k, v in head["provenance"].items() if k != "methods"} == {
        k: v for k, v in prov.items() if k != "methods"}
    size = (run / "ticks.jsonl").stat().st_size
    assert size / summary["sim_time_s"] < 15_000, "the log stays about 10 kB per simulated second"
    page = (run / "run.html").read_text()
    assert "detection confidence 1.00" in page and 'href="data:image/jpeg;base64,' in page


def screenshot(html: Path, png: Path) -> str:
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", "--enable-logging=stderr", "--v=0",
           f"--user-data-dir={png.parent / 'profile'}", f"--screenshot={png}", "--window-size=1200,2400",
           f"file://{html}"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False).stderr


@pytest.mark.slow
def test_pages_of_a_safety_stop_and_of_a_recovery(make_run: tuple[int, str], workdir: Path) -> None:
    rc, out = cli(["run", "configs/faults/wrench_spike_unsafe.yaml", "--out", "runs/unsafe", "--quiet"])
    assert rc == 1 and "FAILURE (safety: wrist force reading" in out
    page = (workdir / "runs/unsafe/run.html").read_text()
    trip = re.search(r"wrist force reading (\d+\.\d) N above the limit 30 N", page)
    assert trip and float(trip.group(1)) > 30.0, "the force that tripped the stop"
    assert "safety 30 N" in page and ">safety<" in page  # the limit on the force chart, the event row
    assert "wrench spike" in page or ">fault<" in page
    rc, out = cli(["run", "configs/faults/nan_wrench.yaml", "--out", "runs/nan", "--quiet"])
    assert rc == 0
    page = (workdir / "runs/nan/run.html").read_text()
    assert ">recovery<" in page and "RetryApproach" in page and "detection confidence" in page
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is absent: apt-get install -y chromium")
    import cv2

    png = workdir / "unsafe.png"
    err = screenshot(workdir / "runs/unsafe/run.html", png)
    assert png.is_file(), err[-500:]
    assert not re.search(r"Uncaught|Failed to load resource|ERR_|CONSOLE\(\d+\).*[Ee]rror", err), err[-800:]
    img = cv2.imread(str(png))
    assert img is not None and float(img.std()) > 10.0, "the screenshot is blank"


def _help_examples() -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices)  # noqa: SLF001 (argparse keeps subparsers here)
    out = []
    for p in sub.choices.values():  # type: ignore[union-attr]
        for line in (p.epilog or "").splitlines():
            if line.strip().startswith("taskctl "):
                out.append(line.split("  (", 1)[0].strip())
    return out


@pytest.mark.slow
def test_every_help_example_runs(make_run: tuple[int, str], workdir: Path) -> None:
    examples = _help_examples()
    assert MAKE_RUN in examples and len(examples) >= 7
    for ex in examples:
        if ex == MAKE_RUN:
            continue  # the make_run fixture ran it
        rc, out = cli(shlex.split(ex)[1:])
        assert rc in (0, 1) and "taskctl: error:" not in out, f"{ex}: {out[-400:]}"


def test_every_override_example_in_help_and_errors_is_valid() -> None:
    from taskctl.bt.loader import load_tree
    from taskctl.run.assembly import load_run_config

    sub = next(a for a in build_parser()._actions if a.choices)  # noqa: SLF001
    helps = [a.help or "" for name in ("run", "tree") for a in sub.choices[name]._actions]  # type: ignore[index]
    errors = "\n".join(f.read_text() for f in (REPO / "taskctl").rglob("*.py") if "commands" not in f.parts)
    found = set(re.findall(r"--set ([A-Za-z_][\w.]*=[\w.-]+)", "\n".join(helps)))
    found |= {m for t in helps for group in re.findall(r"\(((?:[\w.]+=[\w.-]+, )*[\w.]+=[\w.-]+)\)", t)
              for m in group.split(", ")}
    found |= set(re.findall(r"e\.g\. --set ([A-Za-z_][\w.]*=[\w.-]+)", errors))  # examples in error messages
    found = {f for f in found if not re.match(r"[A-Z_]+\.|.*=value$", f)}  # NAME.key=value is the pattern
    assert {"Grasp.force=30", "seed=3", "Align.method=spiral"} <= found
    for item in sorted(found):
        loaded = load_run_config(REPO / "configs" / "gear_assembly.yaml", [item])
        load_tree(loaded.task_path, loaded.tree_overrides)


def test_gui_without_a_display_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc, out = cli(["run", "configs/gear_assembly.yaml", "--gui"])
    assert rc == 2 and out.strip().count("\n") == 0 and "--gui needs a display" in out


def test_a_misspelt_config_key_says_so_with_the_closest_name() -> None:
    rc, out = cli(["run", "configs/gear_assembly.yaml", "--set", "max_sim_tme=5"])
    assert rc == 2 and "unknown config key 'max_sim_tme'; did you mean 'max_sim_time'?" in out
    rc, out = cli(["tree", "configs/gear_assembly.yaml", "--set", "Algn.method=spiral"])
    assert rc == 2 and out.rstrip().endswith("did you mean 'Align'?")


def test_every_set_example_of_the_other_commands_loads() -> None:
    """The `e.g. --set k=v` examples of sample, train, synth, finetune and eval align, applied to
    the config they name (and 1e-4, which YAML 1.1 reads as a string, is the number)."""
    from behaviors.align import AlignParams
    from taskctl.core import config, yaml_io
    from taskctl.evaluation.align import node_overrides
    from taskctl.training.finetune import FinetuneConfig
    from taskctl.training.rl_config import TrainConfig
    from taskctl.training.sample import SampleConfig
    from taskctl.training.synth import SynthConfig

    sub = next(a for a in build_parser()._actions if a.choices)  # noqa: SLF001
    text = []
    for name, p in sub.choices.items():  # type: ignore[union-attr]
        inner = next((a for a in p._actions if a.choices), None)  # noqa: SLF001 (eval/train verbs)
        parsers = [(name, p)] + ([(f"{name} {k}", q) for k, q in inner.choices.items()] if inner else [])
        for label, q in parsers:
            text += [(label, a.help or "") for a in q._actions]  # noqa: SLF001
    examples = {(label, m) for label, h in text for m in re.findall(r"--set ([A-Za-z_][\w.]*=[\w./+-]+)", h)}
    labels = {label for label, _ in examples}
    assert {"sample", "train ppo", "synth", "finetune ppo", "eval align"} <= labels, labels
    for label, item in sorted(examples):
        if label == "sample":
            config.load(SampleConfig, CONFIGS / "sample.yaml", [item])
        elif label.startswith("train") and label != "train detector":
            config.load(TrainConfig, CONFIGS / "train" / f"{label.split()[1]}.yaml", [item])
        elif label == "synth":
            config.build(SynthConfig, yaml_io.apply_overrides({}, [item]), source="synth --set")
        elif label.startswith("finetune"):
            config.load(FinetuneConfig, CONFIGS / "train" / "finetune.yaml", [f"algo={label.split()[1]}", item])
        elif label == "eval align":
            config.build(AlignParams, node_overrides([item]), source="eval align --set")
