"""``taskctl eval detector``: stage 1 (detector + depth -> peg) on fresh simulated scenes.

Each scene is a new pybullet cell whose seed (``10**6 + 10**4 * seed + i``) no training
render uses (``taskctl synth`` renders one cell and draws per-sample poses from
``[seed, index]``), with the scene's own platform randomisation (``PlatformConfig``
defaults: +-40 mm, yaw +-``yaw_range``). The arm is put at a viewing pose as the Return
behaviour gives it (``ReturnParams.view`` +- ``xy_range``, tool yaw 0) by inverse
kinematics (``RobotMotion.solve``, then the joints are set), the held gear at its in-hand
pose (the simulator's :class:`~hw.capabilities.SceneStaging`), and the wrist camera captures a frame. The camera pose comes from kinematics as in
the Detect behaviour; the detector and :func:`localize_platform_top` then give the
platform and :func:`peg_from_platform` (``DetectParams`` defaults) the peg, compared with
the simulator's peg axis.

Latency: ``detector_ms`` is ``Detector.predict`` alone; ``localize_ms`` is predict +
localisation + peg (the whole Detect computation), both with the capture excluded.
Also reported, on the same detections: the box IoU against the platform's segmentation
mask, the peg error of the paper's recipe (:func:`localize_platform`: box centre at the
median depth around it) and of the detected box's centre on the top-face plane without
the depth-refined outline (``refine=False``: the detector's own accuracy).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from behaviors.detect import DetectParams
from behaviors.move import ReturnParams
from hw import registry
from hw.capabilities import SceneRender, SceneStaging, missing_capability
from taskctl.models import resolve
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.perception.detector import YoloDetector
from taskctl.perception.localize import (
    LocalizationError,
    localize_platform,
    localize_platform_top,
    peg_from_platform,
)
from taskctl.perception.metrics import error_stats, iou
from taskctl.training.dataset import box_from_mask

if TYPE_CHECKING:  # torch and pybullet load only when the evaluation runs, not for `taskctl --help`
    from behaviors.detect import DetectParams
    from taskctl.perception.detector import Detector

#: Scene seeds start here (training renders use one cell and per-sample draws).
SCENE_SEED_BASE = 10**6
#: The shipped detector (``DetectParams.weights``).
DEFAULT_WEIGHTS = "models/detector"


def scene_seed(seed: int, i: int) -> int:
    return SCENE_SEED_BASE + 10**4 * seed + i


def _view_pose(rng: np.random.Generator, xy_range: tuple[float, float]) -> np.ndarray:

    r = ReturnParams()
    off = rng.uniform(-1, 1, 2) * np.asarray(xy_range)
    return tool_down(np.asarray(r.view) + (off[0], off[1], 0.0), 0.0 if r.yaw is None else r.yaw)


def evaluate_scene(detector: Detector, seed: int, xy_range: tuple[float, float], yaw_range: float,
                   params: DetectParams, backend: str = "pybullet") -> dict[str, Any]:
    """One fresh scene of the ``backend`` engine's cell: detection, peg error (m), latencies (s),
    box IoU with the mask."""
    system = registry.create({"type": backend, "scene": {"seed": seed, "platform": {"yaw_range": yaw_range}}},
                             "eval detector")
    if not isinstance(system, SceneStaging):
        raise missing_capability(system, SceneStaging, "eval detector")
    if not isinstance(system, SceneRender):
        raise missing_capability(system, SceneRender, "eval detector")
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        X_WT = _view_pose(np.random.default_rng([seed, 11]), xy_range)
        system.set_arm(robot.solve(X_WT))
        system.arm.hold()
        system.place_held_part(robot.tcp_pose())
        frame = system.camera.capture()
        if frame is None:
            raise LocalizationError("the camera dropped the frame")
        X_WC = robot.hand_pose() @ system.camera.X_HC  # extrinsics via kinematics, as Detect
        off = frame.intrinsics.pixel_offset
        peg_P = (*params.peg_offset, params.peg_height)
        assert system.truth is not None  # a simulated cell always has ground truth
        truth = system.truth.peg_top()
        t0 = time.perf_counter()
        det = detector.predict(frame.rgb)
        t1 = time.perf_counter()
        row: dict[str, Any] = {"seed": seed, "view": X_WT[:3, 3].tolist(), "detected": False,
                               "detector_s": t1 - t0, "peg_true": truth.tolist()}
        try:
            est = localize_platform_top(det, frame, X_WC, params.min_confidence, pixel_center_offset=off)
            peg = peg_from_platform(est.position_W, params.platform_yaw, peg_P)
            t2 = time.perf_counter()
        except LocalizationError as exc:
            row["reason"] = str(exc)
            return row
        row.update(detected=True, localize_s=t2 - t0, peg=peg.tolist(),
                   peg_error=float(np.linalg.norm(peg[:2] - truth[:2])), confidence=est.confidence)
        try:
            base = localize_platform(det, frame, X_WC, params.min_confidence, pixel_center_offset=off)
            base_peg = peg_from_platform(base.position_W, params.platform_yaw, peg_P)
            row["paper_recipe_peg_error"] = float(np.linalg.norm(base_peg[:2] - truth[:2]))
            raw = localize_platform_top(det, frame, X_WC, params.min_confidence, pixel_center_offset=off,
                                        refine=False)
            raw_peg = peg_from_platform(raw.position_W, params.platform_yaw, peg_P)
            row["box_centre_peg_error"] = float(np.linalg.norm(raw_peg[:2] - truth[:2]))
        except LocalizationError:
            pass
        _, _, seg = system.render(X_WC, frame.intrinsics, segmentation=True)
        assert seg is not None and det is not None
        mask_box = box_from_mask(system.platform_mask(seg))
        row["box_iou"] = iou(det.box, mask_box) if mask_box is not None else 0.0
        return row
    finally:
        system.shutdown()


def evaluate_detector(weights: str | Path = DEFAULT_WEIGHTS, scenes: int = 100, seed: int = 1,
                      yaw_range: float = 0.0, xy_range: tuple[float, float] = (0.05, 0.05),
                      progress: bool = True, backend: str = "pybullet") -> dict[str, Any]:
    """Stage 1 on ``scenes`` fresh scenes of the ``backend`` engine (``pybullet``, ``mujoco``);
    the summary dict written by ``taskctl eval detector``."""
    from tqdm import tqdm


    params = DetectParams()
    detector = YoloDetector(resolve(weights))
    detector.predict(np.zeros((240, 320, 3), np.uint8))  # first call pays one-off set-up
    rows = []
    for i in tqdm(range(scenes), desc="eval detector", unit="scene", disable=not progress, leave=False):
        rows.append(evaluate_scene(detector, scene_seed(seed, i), xy_range, yaw_range, params, backend))
    ok = [r for r in rows if r["detected"]]

    def mm(key: str) -> dict[str, float]:
        return {k: v * 1e3 for k, v in error_stats([r[key] for r in ok if key in r]).items()}

    def median_ms(key: str) -> float:
        vals = [r[key] for r in rows if key in r]
        return float(np.median(vals) * 1e3) if vals else float("nan")

    ious = [r["box_iou"] for r in ok if "box_iou" in r]
    return {
        "scenes": scenes,
        "backend": backend,
        "detection_rate": len(ok) / scenes if scenes else float("nan"),
        "peg_error_mm": mm("peg_error"),
        "detector_ms_median": median_ms("detector_s"),
        "localize_ms_median": median_ms("localize_s"),
        "latency": "capture excluded; localize = predict + localize_platform_top + peg_from_platform",
        "seed": seed,
        "scene_seeds": [scene_seed(seed, 0), scene_seed(seed, scenes - 1)] if scenes else [],
        "yaw_range_deg": math.degrees(yaw_range),
        "view_xy_range_mm": [v * 1e3 for v in xy_range],
        "weights": str(resolve(weights)),
        "box_iou": {"mean": float(np.mean(ious)) if ious else float("nan"),
                    "min": float(np.min(ious)) if ious else float("nan")},
        "paper_recipe_peg_error_mm": mm("paper_recipe_peg_error"),
        "box_centre_peg_error_mm": mm("box_centre_peg_error"),
        "failures": [{"seed": r["seed"], "reason": r.get("reason", "")} for r in rows if not r["detected"]],
        # per scene, in the units the key names: errors in mm, times in ms
        "per_scene": [{_per_scene_key(k): (v * 1e3 if k.endswith(("_error", "_s")) else v) for k, v in r.items()
                       if k not in ("peg_true", "view", "peg")} for r in rows],
    }


def _per_scene_key(key: str) -> str:
    """``peg_error`` -> ``peg_error_mm``, ``detector_s`` -> ``detector_ms`` (values are scaled by 1e3)."""
    if key.endswith("_error"):
        return key + "_mm"
    return key[:-2] + "_ms" if key.endswith("_s") else key
