"""What a platform detector gives and what the Detect behaviour needs of one: plain types, no
network code (so a task tree loads without torch; the network is :mod:`taskctl.perception.detector`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Detection:
    """A detected platform: ``box`` (x0, y0, x1, y1) in original-image pixels (pixel-edge
    convention, float) and ``confidence`` in [0, 1]."""

    box: tuple[float, float, float, float]
    confidence: float

    @property
    def center(self) -> tuple[float, float]:
        """Box centre (x, y) in pixel-edge coordinates (pixel i spans [i, i + 1))."""
        x0, y0, x1, y1 = self.box
        return ((x0 + x1) / 2.0, (y0 + y1) / 2.0)


@runtime_checkable
class Detector(Protocol):
    """What the Detect behaviour needs: the platform in one RGB frame, or None."""

    def predict(self, rgb: NDArray[np.uint8]) -> Detection | None: ...


@runtime_checkable
class SizedDetector(Detector, Protocol):
    """A detector that says the image shape its network takes (``(height, width, 3)``): a camera
    that renders at the reader's resolution can then render at it (``capture(size=...)``)."""

    @property
    def input_shape(self) -> tuple[int, int, int]: ...


__all__ = ["Detection", "Detector", "SizedDetector"]
