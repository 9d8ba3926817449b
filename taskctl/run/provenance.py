"""What exactly ran: the record that ``summary.json`` and the tick log's start line carry.

The config file and the task file with their sha256, every ``--set`` override with the
nodes (or config key) it hit, each Align's method, each model folder a node loads with its
weights' sha256, the world and its seed, the package version and, when the code sits in a
git checkout, its commit (and whether files were modified). Everything here reads files;
nothing changes the run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import py_trees

from behaviors.align import Align, AlignParams
from behaviors.detect import DetectParams
from taskctl import __version__
from taskctl.bt.nodes import node_info
from taskctl.core import yaml_io
from taskctl.core.errors import TaskCtlError
from taskctl.core.io import MAX_WEIGHTS_BYTES, open_regular
from taskctl.models import resolve
from taskctl.ticklog.writer import node_paths

Behaviour = py_trees.behaviour.Behaviour
CODE_ROOT = Path(__file__).resolve().parents[1]


def file_sha256(path: str | Path, cap: int = MAX_WEIGHTS_BYTES) -> str | None:
    """Hex sha256 of a regular file of at most ``cap`` bytes; None when it cannot be read or is
    no such file (a FIFO, a device, a huge sparse file: nothing here blocks or reads without
    bound; the loader then refuses the file with its own line)."""
    h = hashlib.sha256()
    try:
        with open_regular(path, cap, "file") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except (OSError, TaskCtlError):
        return None
    return h.hexdigest()


def git_state(root: Path = CODE_ROOT) -> dict[str, Any]:
    """``{"commit": sha, "dirty": bool}`` of the checkout holding the code, or {} outside one."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=5, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": commit, "dirty": bool(status.strip())} if len(commit) == 40 else {}


def override_targets(root: Behaviour, overrides: Sequence[str]) -> list[dict[str, Any]]:
    """Each tree override ``NAME.key=value`` with the paths of the nodes it set."""
    out = []
    for item in overrides:
        head = item.partition("=")[0].strip()
        name, _, key = head.partition(".")
        hits = []
        for path, node in node_paths(root):
            info = node_info(node)
            params = info.params if info is not None else None
            fields = {f.name for f in dataclasses.fields(params)} if dataclasses.is_dataclass(params) else set()
            spellings = fields | {f + s for f in fields for s in yaml_io.UNIT_SUFFIXES}
            if node.name == name and key in spellings:
                hits.append(path)
        out.append({"override": item, "nodes": hits})
    return out


def models_and_methods(root: Behaviour) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The model folders the tree's nodes load (with their weights' sha256), and each Align's method."""
    folders: dict[str, Path] = {}
    methods = []
    for path, node in node_paths(root):
        info = node_info(node)
        params = info.params if info is not None else None
        if isinstance(params, DetectParams):
            folders.setdefault(params.weights, resolve(params.weights))
        elif isinstance(params, AlignParams):
            methods.append({"path": path, "method": params.method})
            if params.method != "spiral":
                name = params.policy or f"models/policies/{params.method}"
                folders.setdefault(name, resolve(name))
    models = []
    for name, where in folders.items():
        weights = sorted(where.glob("*.safetensors")) if where.is_dir() else []
        models.append({"folder": name, "resolved": str(where),
                       "weights": [w.name for w in weights],
                       "sha256": file_sha256(weights[0]) if len(weights) == 1 else
                       {w.name: file_sha256(w) for w in weights}})
    return models, methods


def built_world(system: Any, backend: Mapping[str, Any]) -> dict[str, Any]:
    """The backend and world of the system that was built (not of a config's defaults): the
    system's own ``world`` (a simulated cell's realistic or ideal, or whatever a backend declares,
    e.g. a real cell's); ``ideal`` for a backend that draws no imperfections and declares none."""
    scene = backend.get("scene")
    world = getattr(system, "world", None) or "ideal"
    return {"backend": backend.get("type"), "system": type(system).__name__, "world": str(world),
            "scene_seed": scene.get("seed") if isinstance(scene, Mapping) else None}


def built_methods(root: Behaviour) -> list[dict[str, Any]]:
    """Each Align node as it was set up: its method, the policy it loaded (folder, the manifest's
    algorithm and the weights' sha256 the loader checked) and the decodings between the network
    and the servo. Read after the tree's setup, from the nodes themselves."""
    out: list[dict[str, Any]] = []
    for path, node in node_paths(root):
        if not isinstance(node, Align):
            continue
        rec: dict[str, Any] = {"path": path, "method": node.p.method}
        pol = node.policy
        if pol is not None:
            rec |= {"policy": node.p.policy or f"models/policies/{node.p.method}", "algo": pol.algo,
                    "weights_sha256": pol.manifest.get("weights", {}).get("sha256")}
        rec["decoding"] = node.decoding.record()
        out.append(rec)
    return out


def _mapped_libfranka() -> list[str]:
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    return sorted({line.split()[-1] for line in maps.splitlines() if "libfranka" in line and ".so." in line})


def driver_versions(backend: Mapping[str, Any]) -> dict[str, Any] | None:
    """The robot driver stack a backend runs on (the ``franka`` backend: franky-control, the
    libfranka it bundles, franky-sim when simulated), from the installed packages' metadata."""
    if backend.get("type") != "franka":
        return None
    from importlib import metadata

    out: dict[str, Any] = {"robot": backend.get("robot", "fr3")}
    for dist in ("franky-control", "franky-sim"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    # libfranka ships inside franky-control's wheel as libfranka-<hash>.so.<version>: the one this
    # process mapped (a run has loaded franky), else the wheel's
    libs = _mapped_libfranka()
    try:
        libs = libs or [str(f) for f in metadata.files("franky-control") or [] if "libfranka" in str(f)]
    except metadata.PackageNotFoundError:
        pass
    out["libfranka"] = libs[0].split(".so.")[-1] if libs else None
    sim = backend.get("sim")
    out["simulated"] = bool(sim.get("enabled")) if isinstance(sim, Mapping) else False
    return out


def provenance(*, config_path: Path, task_path: Path, config_overrides: Sequence[str], tree_overrides: Sequence[str],
               root: Behaviour, backend: Mapping[str, Any], system: Any = None,
               faults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The whole record (see the module doc); ``system``: the built system, whose world it names;
    ``faults``: the run's ``faults:`` section (SI), if any."""
    models, methods = models_and_methods(root)
    scene = backend.get("scene")
    return {
        "config": {"path": str(config_path), "sha256": file_sha256(config_path)},
        "task": {"path": str(task_path), "sha256": file_sha256(task_path)},
        "overrides": [{"override": o, "target": "config"} for o in config_overrides]
        + override_targets(root, tree_overrides),
        "methods": methods,
        "models": models,
        "world": built_world(system, backend) if system is not None else
        {"backend": backend.get("type"), "world": backend.get("world", "realistic"),
         "scene_seed": scene.get("seed") if isinstance(scene, Mapping) else None},
        "faults": dict(faults) if faults is not None else None,
        "driver": driver_versions(backend),
        "code": {"version": __version__, **git_state()},
    }


__all__ = ["built_methods", "built_world", "driver_versions", "file_sha256", "git_state", "models_and_methods",
           "override_targets", "provenance"]
