"""Stage 1: find the target platform with the detector and depth; write the peg position."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors.base import RobotLeaf
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.config import param, positive
from taskctl.models import resolve
from taskctl.perception.detection import Detector, SizedDetector
from taskctl.perception.localize import LocalizationError, localize_platform_top, peg_from_platform


@dataclass(frozen=True, kw_only=True)
class DetectParams:
    weights: str = param("models/detector", unit="path",
                         doc="the detector folder (manifest.json + weights); models/ = shipped")
    min_confidence: float = positive(0.5, unit="1", doc="the least detection score accepted")
    peg_offset: tuple[float, float] = param((-0.025, 0.0), unit="m",
                                            doc="the peg axis from the platform centre, in the platform frame")
    platform_yaw: float = param(0.0, unit="rad",
                                doc="the platform's nominal yaw (the detector gives a box, not a yaw)")
    peg_height: float = positive(0.016, unit="m", doc="the peg top above the platform's top face")
    settle: float = param(0.15, unit="s", doc="held still before the picture (no motion blur, the arm at rest)")


def load_detector(weights: str, models: dict[str, Any]) -> Detector:
    key = f"detector:{weights}"
    if key not in models:
        from taskctl.perception.detector import (
            YoloDetector,  # the network (torch) when a tree loads one
        )

        models[key] = YoloDetector(resolve(weights))
    return models[key]


@register("Detect", params=DetectParams)
class Detect(RobotLeaf):
    """Detect the platform in the wrist RGB-D image and localise the peg in 3D."""

    def __init__(self, name: str, params: DetectParams) -> None:
        super().__init__(name)
        self.p = params
        self.keys(write=(keys.PEG_POSITION, keys.PLATFORM_POSITION))
        self.detector: Detector | None = None
        self._t = 0.0

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self.detector = load_detector(self.p.weights, self.models)

    def initialise(self) -> None:
        self._t = self.now()

    def update(self) -> Status:
        self.arm.hold()
        if self.now() - self._t < self.p.settle:
            self.feedback_message = "settling before the picture"
            return Status.RUNNING
        assert self.detector is not None
        # the detector's input size: a camera rendering at the reader's resolution renders at it
        size = self.detector.input_shape if isinstance(self.detector, SizedDetector) else None
        frame = self.sys.camera.capture(size=size)
        if frame is None:
            self.feedback_message = "the camera dropped the frame"
            return Status.FAILURE
        X_WC = self.arm.hand_pose() @ self.sys.camera.X_HC  # extrinsics via kinematics
        try:
            det = self.detector.predict(frame.rgb)
            # the top face's centre: its height from depth, its outline refined by depth
            # (the mounted gear and the side faces would bias the box centre / depth)
            est = localize_platform_top(det, frame, X_WC, self.p.min_confidence,
                                        pixel_center_offset=frame.intrinsics.pixel_offset)
        except LocalizationError as exc:
            self.feedback_message = str(exc)
            return Status.FAILURE
        top = est.position_W.copy()
        peg = peg_from_platform(top, self.p.platform_yaw, (*self.p.peg_offset, self.p.peg_height))
        self.bb.set(keys.PLATFORM_POSITION, top)
        self.bb.set(keys.PEG_POSITION, peg)
        self.feedback_message = (f"platform at {np.round(top * 1e3, 1).tolist()} mm "
                                 f"(confidence {est.confidence:.2f}); peg at {np.round(peg * 1e3, 1).tolist()} mm")
        return Status.SUCCESS
