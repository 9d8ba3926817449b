"""Policy files: load a policy folder (safetensors + manifest) in plain torch, for running a tree.

Written by :mod:`taskctl.training.sb3` (export of a trained Stable-Baselines3 model, and the
one-time conversion of a trusted ``.zip``); this module imports neither SB3 nor gymnasium.

A policy directory holds two files, both written atomically:

- ``policy.safetensors``: the inference tensors only, under canonical names
  (``features.*`` = the CNN trunk, ``head.*`` = the MLP head, ``log_std`` for PPO). PPO's
  aliased copies of the shared extractor (``pi_features_extractor``,
  ``vf_features_extractor``), its value branch and DQN's target network are dropped.
- ``manifest.json``: algo, architecture, observation shape, action spec, the weights'
  sha256, and provenance (config, seed, grid file sha256 and meta, offline metrics, train
  wall time).

:func:`load_policy` rebuilds the network from the manifest, checks the sha256 and loads the
tensors with safetensors: nothing is unpickled, and SB3 ``.zip`` files are refused (an operator
converts a trusted one once, explicitly: ``taskctl import-policy MODEL.zip --trust-pickle``).

:func:`read_manifest` checks every field it hands on (JSON type, range, sizes bounded so a
forged manifest cannot ask for gigabytes), that the weights file named stays inside the
policy folder, and :func:`load_policy` runs the network once on a blank observation, so an
observation shape it cannot take is refused at load, not at the first step.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from taskctl.core.errors import ModelError
from taskctl.core.io import (
    MAX_MANIFEST_BYTES,
    MAX_WEIGHTS_BYTES,
    load_json,
    open_regular,
    read_bounded,
)
from taskctl.policy.actions import CURVES, DEFAULT_MAX_STEP, DISCRETE_OFFSETS, continuous_offsets
from taskctl.policy.networks import ARCHITECTURE, ARCHITECTURE_WRENCH, IMAGE_POOLS, AlignNet
from taskctl.policy.observation import HISTORY_DIM, HISTORY_LAST_STEP, WRENCH_DIM, reads_history

MANIFEST_NAME = "manifest.json"
WEIGHTS_NAME = "policy.safetensors"
MANIFEST_FORMAT = "taskctl-policy"
MANIFEST_VERSION = 1
_REFUSED_SUFFIXES = (".zip", ".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".bin")
#: Bounds on a manifest's sizes: image side (px), layer width, hidden layers, outputs.
MAX_SIDE, MAX_WIDTH, MAX_LAYERS, MAX_OUTPUTS = 1024, 4096, 8, 1024
#: m: the largest PPO step a manifest may scale its actions to (the shipped ones use 5 mm).
MAX_STEP_LIMIT = 0.05
#: The keys of a feeling policy's touch (``obs_wrench.touch``) a policy acts on: the first
#: three required, the rest (later records) optional (:meth:`TouchParams.from_record`).
TOUCH_KEYS = ("lift", "press_force", "rest_time", "tare", "tare_settle", "average")


# -- load --------------------------------------------------------------------------------
Obs = np.ndarray | Mapping[str, np.ndarray]


class AlignPolicy:
    """A loaded alignment policy: observation in, (dx, dy) gear offset in metres out.

    ``predict(obs)`` takes one uint8 (H, W, 3) RGB image of ``obs_shape`` or, for a feeling
    policy (:attr:`wrench_dim` > 0), ``{"image": ..., "wrench": (6,) float32}`` (``(8,)``, the
    wrench then the last step, for one with :attr:`history`). DQN returns
    the step of its argmax action (always greedy); PPO its mean action clipped to [-1, 1]
    times ``max_step`` (or, with ``deterministic=False``, a seeded sample of its Gaussian).
    :attr:`touch` holds the touch a feeling policy's readings were recorded with (lift m,
    press_force N, rest_time s), or None.
    """

    def __init__(self, net: AlignNet, manifest: Mapping[str, Any], *, seed: int = 0) -> None:
        self.net = net.eval()
        self.manifest = dict(manifest)
        self.algo: str = str(manifest["algo"])
        self.obs_shape: tuple[int, int, int] = tuple(int(v) for v in manifest["obs_shape"])  # type: ignore[assignment]
        self.wrench_dim = net.wrench.in_dim if net.wrench is not None else 0
        ow = manifest.get("obs_wrench")
        self.touch: dict[str, float] | None = (
            {k: float(v) for k, v in ow["touch"].items() if k in TOUCH_KEYS}
            if self.wrench_dim and isinstance(ow, dict) else None)
        #: the policy reads its own last step after the wrench (``obs_wrench.history``; its caller
        #: appends :func:`taskctl.policy.observation.history_features` to the wrench features)
        self.history = bool(self.wrench_dim) and reads_history(self.manifest)
        action = manifest["action"]
        self.max_step = float(action.get("max_step_m", DEFAULT_MAX_STEP))
        self.curve = str(action.get("curve", "linear"))
        self.offsets = np.asarray(action.get("offsets_m", DISCRETE_OFFSETS), dtype=np.float64)
        self._rng = np.random.default_rng(seed)

    def _tensors(self, obs: Obs, batched: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.wrench_dim:
            if not isinstance(obs, Mapping) or "image" not in obs or "wrench" not in obs:
                raise ModelError("this policy reads the wrench: its input is {'image': uint8 (H, W, 3), "
                                 f"'wrench': float32 ({self.wrench_dim},)}}")
            img, wr = np.asarray(obs["image"]), np.asarray(obs["wrench"], dtype=np.float32)
            want = (img.shape[0], self.wrench_dim) if batched else (self.wrench_dim,)
            if wr.shape != want or not np.all(np.isfinite(wr)):
                what = " (the wrench features, then the last step: history_features)" if self.history else ""
                got = "a value that is not finite" if wr.shape == want else f"shape {tuple(wr.shape)}"
                raise ModelError(f"policy wrench input must be finite float32 ({self.wrench_dim},){what} an "
                                 f"observation, got {got}")
            w_t: torch.Tensor | None = torch.as_tensor(wr if batched else wr[None])
        else:
            if isinstance(obs, Mapping):
                raise ModelError("this policy reads the image alone: pass the uint8 (H, W, 3) image")
            img, w_t = np.asarray(obs), None
        expect = self.obs_shape if not batched else (img.shape[0], *self.obs_shape)
        if img.dtype != np.uint8 or img.shape != expect:
            raise ModelError(
                f"policy input must be uint8 {'(N, ' if batched else '('}{', '.join(map(str, self.obs_shape))}) "
                f"RGB, got {img.dtype} {img.shape}; resize the camera image to the policy's obs_shape"
            )
        x = torch.as_tensor(img if batched else img[None])
        return x.permute(0, 3, 1, 2).float() / 255.0, w_t

    @torch.inference_mode()
    def actions_batch(self, obs: Obs, deterministic: bool = True) -> np.ndarray:
        """Raw actions for a batch (N, H, W, 3) (or a dict of batches): DQN int indices (N,),
        PPO float32 (N, 2) in [-1, 1]."""
        out = self.net(*self._tensors(obs, batched=True))
        if self.algo == "dqn":
            return out.argmax(dim=1).numpy()
        mean = out.numpy().astype(np.float32)
        if not deterministic:
            assert self.net.log_std is not None
            std = np.exp(self.net.log_std.numpy()).astype(np.float32)
            mean = mean + std * self._rng.standard_normal(mean.shape).astype(np.float32)
        return np.clip(mean, -1.0, 1.0)

    def _one(self, obs: Obs) -> Obs:
        if isinstance(obs, Mapping):
            return {k: np.asarray(v)[None] for k, v in obs.items()}
        return np.asarray(obs)[None]

    def predict_action(self, obs: Obs, deterministic: bool = True) -> int | np.ndarray:
        """Raw action for one observation: DQN index, PPO (2,) float32 in [-1, 1]."""
        a = self.actions_batch(self._one(obs), deterministic)[0]
        return int(a) if self.algo == "dqn" else a

    def offsets_of(self, actions: np.ndarray) -> np.ndarray:
        """(N, 2) metres commanded by raw ``actions``."""
        if self.algo == "dqn":
            return np.asarray(self.offsets[np.asarray(actions, dtype=np.int64)], dtype=np.float64)
        return continuous_offsets(actions, self.max_step, self.curve)

    @torch.inference_mode()
    def ranked_offsets_batch(self, obs: Obs) -> np.ndarray:
        """(N, K, 2) metres: a DQN's K offsets for each observation, highest Q-value first
        (Align's ``avoid_revisits`` takes the first that does not return to a visited point)."""
        if self.algo != "dqn":
            raise ModelError(f"a {self.algo} policy has no ranking of its actions; only a DQN (discrete) has one")
        q = self.net(*self._tensors(obs, batched=True)).numpy()
        order = np.argsort(-q, axis=1, kind="stable")
        return np.asarray(self.offsets[order], dtype=np.float64)

    def ranked_offsets(self, obs: Obs) -> np.ndarray:
        """(K, 2) metres: a DQN's offsets for one observation, highest Q-value first."""
        return self.ranked_offsets_batch(self._one(obs))[0]

    def predict_batch(self, obs: Obs, deterministic: bool = True) -> np.ndarray:
        """(N, 2) offsets in metres for a batch of observations."""
        return self.offsets_of(self.actions_batch(obs, deterministic))

    def predict(self, obs: Obs, deterministic: bool = True) -> np.ndarray:
        """(dx, dy) metres for one observation."""
        return self.predict_batch(self._one(obs), deterministic)[0]


def _manifest_path(path: Path) -> Path:
    if path.suffix.lower() in _REFUSED_SUFFIXES:
        raise ModelError(
            f"{path}: refusing to load a {path.suffix} file (pickle-based formats can run code); "
            f"load a policy directory with {MANIFEST_NAME} and {WEIGHTS_NAME}"
        )
    if path.is_dir():
        return path / MANIFEST_NAME
    if path.suffix == ".safetensors":
        return path.with_name(MANIFEST_NAME)
    return path


def read_manifest(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """(manifest path, manifest) for a policy dir, manifest file or weights file."""
    mpath = _manifest_path(Path(path))
    if not mpath.is_file():
        raise ModelError(f"{mpath}: policy manifest not found; train one with `taskctl train ppo|dqn`")
    try:
        manifest = load_json(read_bounded(mpath, MAX_MANIFEST_BYTES, "policy manifest", ModelError))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{mpath}: unreadable manifest ({exc.__class__.__name__}: {exc})".replace("\n", " ")) from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise ModelError(f"{mpath}: not a taskctl policy manifest (expected format {MANIFEST_FORMAT!r})")
    if manifest.get("format_version") != MANIFEST_VERSION:
        raise ModelError(f"{mpath}: manifest format_version {manifest.get('format_version')!r} is not supported (expected {MANIFEST_VERSION})")
    for key in ("algo", "architecture", "obs_shape", "action", "weights"):
        if key not in manifest:
            raise ModelError(f"{mpath}: manifest lacks key {key!r}")
    if manifest["algo"] not in ("ppo", "dqn"):
        raise ModelError(f"{mpath}: key 'algo': {manifest['algo']!r} is not one of 'ppo', 'dqn'")
    _check_fields(mpath, manifest)
    return mpath, manifest


def _int(x: Any, low: int, high: int) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and low <= x <= high


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_fields(mpath: Path, m: dict[str, Any]) -> None:
    """Every field :func:`load_policy` and :class:`AlignPolicy` use: its JSON type and range."""

    def bad(key: str, want: str, got: Any) -> ModelError:
        return ModelError(f"{mpath}: key {key!r}: expected {want}, got {json.dumps(got)[:80]}")

    w = m["weights"]
    if not isinstance(w, dict) or not isinstance(w.get("sha256"), str):
        raise bad("weights", "an object with a 'sha256' string", w)
    file = w.get("file", WEIGHTS_NAME)
    if not isinstance(file, str) or not file:
        raise bad("weights.file", "a file name", file)
    folder = mpath.parent.resolve()
    if not (folder / file).resolve().is_relative_to(folder):
        raise ModelError(f"{mpath}: key 'weights.file': {file!r} lies outside the policy folder; "
                         "a manifest names a file beside it")
    arch = m["architecture"]
    if not isinstance(arch, dict):
        raise bad("architecture", "an object", arch)
    for key, low, high in (("in_channels", 3, 3), ("features_dim", 1, MAX_WIDTH), ("n_outputs", 1, MAX_OUTPUTS)):
        if not _int(arch.get(key), low, high):
            raise bad(f"architecture.{key}", f"an integer in [{low}, {high}]" if low < high else str(low), arch.get(key))
    if arch.get("image_pool", 1) not in IMAGE_POOLS or isinstance(arch.get("image_pool", 1), bool):
        raise bad("architecture.image_pool", " or ".join(map(str, IMAGE_POOLS)), arch.get("image_pool"))
    hidden = arch.get("net_arch")
    if not (isinstance(hidden, list) and len(hidden) <= MAX_LAYERS and all(_int(v, 1, MAX_WIDTH) for v in hidden)):
        raise bad("architecture.net_arch", f"a list of at most {MAX_LAYERS} widths in [1, {MAX_WIDTH}]", hidden)
    if arch.get("name") == ARCHITECTURE_WRENCH:
        for key in ("wrench_dim", "wrench_hidden"):
            if not _int(arch.get(key), 1, MAX_WIDTH):
                raise bad(f"architecture.{key}", f"an integer in [1, {MAX_WIDTH}]", arch.get(key))
        ow = m.get("obs_wrench")
        history = ow.get("history") if isinstance(ow, dict) else None
        if history not in (None, HISTORY_LAST_STEP):
            raise bad("obs_wrench.history", f"{HISTORY_LAST_STEP!r} (the policy's last step) or absent", history)
        want_dim = WRENCH_DIM + (HISTORY_DIM if history else 0)
        if arch["wrench_dim"] != want_dim:
            what = "force and torque, then the last step" if history else "force and torque"
            raise bad("architecture.wrench_dim", f"{want_dim} ({what})", arch["wrench_dim"])
        touch = ow.get("touch", {}) if isinstance(ow, dict) else None
        if not isinstance(touch, dict) or not all(_number(touch.get(k)) and touch[k] > 0
                                                  for k in ("lift", "press_force", "rest_time")):
            raise bad("obs_wrench.touch", "an object with lift (m), press_force (N) and rest_time (s) > 0", touch)
        if not isinstance(touch.get("tare", False), bool):
            raise bad("obs_wrench.touch.tare", "true or false", touch.get("tare"))
        if not (_number(touch.get("tare_settle", 0.03)) and touch.get("tare_settle", 0.03) > 0):
            raise bad("obs_wrench.touch.tare_settle", "a number of seconds > 0", touch.get("tare_settle"))
        if not _int(touch.get("average", 1), 1, 1000):
            raise bad("obs_wrench.touch.average", "an integer in [1, 1000]", touch.get("average"))
    shape = m["obs_shape"]
    if not (isinstance(shape, list) and len(shape) == 3 and shape[2] == 3
            and all(_int(v, 1, MAX_SIDE) for v in shape[:2])):
        raise bad("obs_shape", f"[H, W, 3] with H and W in [1, {MAX_SIDE}]", shape)
    _check_action(m, arch["n_outputs"], bad)
    _check_deployment(m, bad)


def _check_deployment(m: dict[str, Any], bad: Callable[[str, str, Any], ModelError]) -> None:
    """``decoding`` (the hand-written decodings the policy was chosen with, Align's ``decode``)
    and ``training_cells`` (the scene seeds of the records it was trained on), both optional."""
    dec = m.get("decoding", {})
    if not isinstance(dec, dict) or set(dec) - {"schedule", "revisits"}:
        raise bad("decoding", "an object with 'schedule' and/or 'revisits'", dec)
    sched = dec.get("schedule")
    if sched is not None and not (isinstance(sched, dict) and all(
            _number(sched.get(k)) and 0 < sched[k] <= 1 for k in ("step_decay", "step_min_gain"))):
        raise bad("decoding.schedule", "{step_decay, step_min_gain} in (0, 1]", sched)
    if not isinstance(dec.get("revisits", False), bool) or (dec.get("revisits") and m["algo"] != "dqn"):
        raise bad("decoding.revisits", "true or false (true for a DQN only)", dec.get("revisits"))
    cells = m.get("training_cells", {"scene_seeds": []})
    seeds = cells.get("scene_seeds") if isinstance(cells, dict) else None
    if not (isinstance(seeds, list) and len(seeds) <= 10_000 and all(_int(v, 0, 2**63 - 1) for v in seeds)):
        raise bad("training_cells.scene_seeds", "a list of at most 10000 scene seeds (integers >= 0)", seeds)


def training_scene_seeds(manifest: Mapping[str, Any]) -> frozenset[int]:
    """The scene seeds of the cells a policy's records were taken in (its manifest's ``training_cells``)."""
    cells = manifest.get("training_cells") or {}
    return frozenset(int(v) for v in cells.get("scene_seeds", []))


def _check_action(m: dict[str, Any], n_outputs: int, bad: Callable[[str, str, Any], ModelError]) -> None:
    action = m["action"]
    if not isinstance(action, dict):
        raise bad("action", "an object", action)
    if m["algo"] == "ppo":
        step = action.get("max_step_m", DEFAULT_MAX_STEP)
        if not (_number(step) and 0 < step <= MAX_STEP_LIMIT):
            raise bad("action.max_step_m", f"a step in metres in (0, {MAX_STEP_LIMIT}]", step)
        if action.get("curve", "linear") not in CURVES:
            raise bad("action.curve", f"one of {', '.join(CURVES)}", action.get("curve"))
        if n_outputs != 2:
            raise bad("architecture.n_outputs", "2 (dx, dy) for PPO", n_outputs)
        return
    offsets = action.get("offsets_m", [list(o) for o in DISCRETE_OFFSETS])
    if not (isinstance(offsets, list) and len(offsets) == n_outputs and all(
            isinstance(o, list) and len(o) == 2 and all(_number(v) and abs(v) <= MAX_STEP_LIMIT for v in o)
            for o in offsets)):
        raise bad("action.offsets_m", f"{n_outputs} [dx, dy] steps in metres (one per output, |v| <= "
                  f"{MAX_STEP_LIMIT})", offsets)


def read_weights(wfile: Path, wspec: Mapping[str, Any]) -> bytes:
    """The weights file's bytes, once known to be a regular file of the manifest's
    ``weights.bytes`` (when it states them) and at most :data:`~taskctl.core.io.MAX_WEIGHTS_BYTES`."""
    declared = wspec.get("bytes")
    if declared is not None and not (isinstance(declared, int) and not isinstance(declared, bool)
                                     and 0 < declared <= MAX_WEIGHTS_BYTES):
        raise ModelError(f"{wfile}: the manifest's weights.bytes {json.dumps(declared)[:40]} is not a size in "
                         f"[1, {MAX_WEIGHTS_BYTES}]")
    with open_regular(wfile, MAX_WEIGHTS_BYTES, "policy weights file", ModelError) as fh:
        size = os.fstat(fh.fileno()).st_size
        if declared is not None and size != declared:
            raise ModelError(f"{wfile}: {size} bytes does not match the manifest's {declared}; the file is "
                             "corrupt or belongs to another policy -- re-export it")
        return fh.read((declared or MAX_WEIGHTS_BYTES) + 1)


def load_policy(path: str | Path, *, seed: int = 0) -> AlignPolicy:
    """Load a policy from its directory (or its manifest / weights file); never unpickles.

    Raises :class:`ModelError` (one line) when a file is missing, the weights' sha256 does
    not match the manifest, the tensors are corrupt, or they do not fit the architecture.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load as st_load

    mpath, manifest = read_manifest(path)
    wspec = manifest["weights"]
    wfile = mpath.parent / str(wspec.get("file", WEIGHTS_NAME))
    if wfile.suffix != ".safetensors":
        raise ModelError(f"{mpath}: weights file {wfile.name!r} is not a .safetensors file; refusing to load it")
    if not wfile.exists():
        raise ModelError(f"{wfile}: weights file not found (listed in {mpath.name})")
    payload = read_weights(wfile, wspec)
    digest = hashlib.sha256(payload).hexdigest()
    if digest != wspec.get("sha256"):
        raise ModelError(
            f"{wfile}: sha256 {digest[:12]}... does not match the manifest's {str(wspec.get('sha256'))[:12]}...; "
            "the file is corrupt or belongs to another policy -- re-export it"
        )
    try:
        tensors = st_load(payload)
    except (SafetensorError, ValueError, RuntimeError) as exc:
        raise ModelError(f"{wfile}: corrupt safetensors file ({exc})".replace("\n", " ")) from None
    arch = manifest["architecture"]
    if arch.get("name") not in (ARCHITECTURE, ARCHITECTURE_WRENCH):
        raise ModelError(f"{mpath}: architecture {arch.get('name')!r} is not supported "
                         f"(expected {ARCHITECTURE!r} or {ARCHITECTURE_WRENCH!r})")
    algo = manifest["algo"]
    wrench_dim = int(arch.get("wrench_dim", 0)) if arch["name"] == ARCHITECTURE_WRENCH else 0
    try:
        net = AlignNet(
            in_channels=int(arch["in_channels"]),
            features_dim=int(arch["features_dim"]),
            net_arch=[int(v) for v in arch["net_arch"]],
            n_outputs=int(arch["n_outputs"]),
            with_log_std=algo == "ppo",
            wrench_dim=wrench_dim,
            wrench_hidden=int(arch.get("wrench_hidden", 0)),
            image_pool=int(arch.get("image_pool", 1)),
        )
        net.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{mpath}: bad architecture entry ({exc})") from None
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise ModelError(f"{wfile}: tensors do not fit the manifest's architecture ({' '.join(first)[:300]})") from None
    h, w, c = manifest["obs_shape"]
    try:
        with torch.inference_mode():
            net.eval()(torch.zeros(1, c, h, w), torch.zeros(1, wrench_dim) if wrench_dim else None)
    except RuntimeError:
        raise ModelError(f"{mpath}: key 'obs_shape': the network cannot take {h} x {w} images "
                         "(the alignment CNN needs at least 8 x 8)") from None
    return AlignPolicy(net, manifest, seed=seed)
