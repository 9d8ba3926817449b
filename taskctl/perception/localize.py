"""3-D localisation of the platform from a detected box and the depth image.

Frames: ``C`` the camera optical frame (z forward, x right, y down), ``W`` the world,
``P`` the platform (origin at the detected platform point, z up, x along the platform's
yaw). ``X_WC`` is the 4x4 pose of C in W. Units: m, rad; image coordinates in pixels.

Two pixel conventions meet here:

* Boxes (:class:`~taskctl.perception.detector.Detection`) use the pixel-edge convention:
  column ``i`` spans ``[i, i + 1)``, so a box centre ``x`` lies on column index ``x - 0.5``.
* The intrinsics (fx, fy, cx, cy) act on *image points* (u, v). Which image point a pixel
  (column i, row r) sees depends on the camera: ``(u, v) = (i + du, r + dv)`` with
  ``pixel_center_offset = (du, dv)``. OpenCV-calibrated cameras (a RealSense) use
  :data:`OPENCV_PIXEL_OFFSET` = (0, 0); pybullet's TinyRenderer, measured against metric
  depth, sees ``(u = i, v = r + 1)``: :data:`PYBULLET_PIXEL_OFFSET` = (0, 1) (half-pixel
  centres raised its error from 0.001 mm to 0.02 mm). The offset is in pixels of the image
  being read, whatever its resolution.

Two estimators: :func:`localize_platform` back-projects the box centre at the median depth
of a window about it (the paper's recipe). On the real cell that window lands on the
mounted 40-tooth gear, 12 mm above the plate, and a 3-D plate seen from the side has a box
that also holds a side face: measured with perfect (mask) boxes, 2.3 mm mean and 4.9 mm
p95 peg error. :func:`localize_platform_top` measures the height of the plate's top face
(the dominant horizontal surface in the box, robust to the gear and the peg standing on
it), shrinks the box to the pixels at or above that height (the top face's silhouette,
without the side faces) and intersects the ray through that box's centre with the plane of
the top face: 0.1-0.3 mm with mask boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw.readings import CameraIntrinsics, RGBDFrame
from taskctl.core.errors import TaskCtlError

if TYPE_CHECKING:  # the detector module imports torch; localisation does not need it
    from taskctl.perception.detection import Detection

#: ``pixel_center_offset`` of OpenCV-convention cameras (pixel centres on integer points).
OPENCV_PIXEL_OFFSET: tuple[float, float] = (0.0, 0.0)
#: ``pixel_center_offset`` of pybullet's TinyRenderer (pixel (i, r) sees (i, r + 1)).
PYBULLET_PIXEL_OFFSET: tuple[float, float] = (0.0, 1.0)


class LocalizationError(TaskCtlError):
    """The platform could not be localised (no / weak detection, no valid depth)."""

    exit_code = 1


@dataclass(frozen=True)
class PlatformEstimate:
    """The platform point seen at the box centre.

    ``position_W`` / ``position_C`` (3,) m; ``depth`` m along the optical axis;
    ``image_point`` (u, v) px fed to the intrinsics; ``box`` px (pixel-edge);
    ``confidence`` of the detection.
    """

    position_W: NDArray[np.float64]
    position_C: NDArray[np.float64]
    depth: float
    image_point: tuple[float, float]
    box: tuple[float, float, float, float]
    confidence: float
    #: :func:`localize_platform_top` only: the top face's box (px) and its height in W (m)
    top_box: tuple[float, float, float, float] | None = None
    top_height: float | None = None


def pixel_to_camera(u: float, v: float, depth: float, intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Back-project image point (u, v) at ``depth`` (m along the optical axis) into C."""
    k = intrinsics
    return np.array([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth], dtype=float)


def camera_to_pixel(p_C: ArrayLike, intrinsics: CameraIntrinsics) -> tuple[float, float, float]:
    """Project a point in C to (u, v, depth); the inverse of :func:`pixel_to_camera`."""
    x, y, z = (float(c) for c in np.asarray(p_C, dtype=float).reshape(3))
    if not z > 0:
        raise LocalizationError(f"point {x, y, z} is not in front of the camera (z <= 0)")
    k = intrinsics
    return (k.fx * x / z + k.cx, k.fy * y / z + k.cy, z)


def _check_pose(X: ArrayLike, name: str) -> NDArray[np.float64]:
    T = np.asarray(X, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise LocalizationError(f"{name} must be a finite 4x4 pose, got shape {T.shape}")
    return T


def camera_to_world(p_C: ArrayLike, X_WC: ArrayLike) -> NDArray[np.float64]:
    """A point expressed in C, expressed in W: ``R_WC p_C + p_WC``."""
    T = _check_pose(X_WC, "X_WC")
    return np.asarray(T[:3, :3] @ np.asarray(p_C, dtype=float).reshape(3) + T[:3, 3], dtype=float)


def world_to_camera(p_W: ArrayLike, X_WC: ArrayLike) -> NDArray[np.float64]:
    """A point expressed in W, expressed in C: ``R_WC^T (p_W - p_WC)``."""
    T = _check_pose(X_WC, "X_WC")
    return np.asarray(T[:3, :3].T @ (np.asarray(p_W, dtype=float).reshape(3) - T[:3, 3]), dtype=float)


def box_image_point(
    box: tuple[float, float, float, float] | ArrayLike,
    pixel_center_offset: tuple[float, float] = OPENCV_PIXEL_OFFSET,
) -> tuple[float, float]:
    """Image point (u, v) of a pixel-edge box's centre under the given pixel convention."""
    x0, y0, x1, y1 = (float(c) for c in np.asarray(box, dtype=float).reshape(4))
    du, dv = pixel_center_offset
    return ((x0 + x1) / 2.0 - 0.5 + du, (y0 + y1) / 2.0 - 0.5 + dv)


def robust_depth(
    depth: NDArray[np.floating[Any]],
    box: tuple[float, float, float, float] | ArrayLike,
    window_frac: float = 0.3,
    near: float = 0.05,
    far: float = 2.0,
) -> float:
    """Median valid depth (m) in a window about the box centre.

    The window spans ``window_frac`` of the box's width and height (at least one pixel),
    centred on the box centre. Valid = finite, non-zero and within [near, far]. Raises
    :class:`LocalizationError` when the window holds no valid depth.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise LocalizationError(f"depth image must be 2-D (H, W), got shape {d.shape}")
    if not 0 < window_frac <= 1:
        raise LocalizationError(f"window_frac must be in (0, 1], got {window_frac}")
    x0, y0, x1, y1 = (float(c) for c in np.asarray(box, dtype=float).reshape(4))
    if not all(math.isfinite(c) for c in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise LocalizationError(f"box {(x0, y0, x1, y1)} is empty or not finite")
    h, w = d.shape
    xc, yc = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    hw, hh = window_frac * (x1 - x0) / 2.0, window_frac * (y1 - y0) / 2.0
    c0, c1 = int(math.floor(xc - hw)), int(math.ceil(xc + hw))
    r0, r1 = int(math.floor(yc - hh)), int(math.ceil(yc + hh))
    c1, r1 = max(c1, c0 + 1), max(r1, r0 + 1)
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, w), min(r1, h)
    if c1 <= c0 or r1 <= r0:
        raise LocalizationError(f"box {(x0, y0, x1, y1)} lies outside the {w}x{h} depth image")
    win = d[r0:r1, c0:c1].astype(float).ravel()
    valid = win[np.isfinite(win) & (win != 0) & (win >= near) & (win <= far)]
    if valid.size == 0:
        raise LocalizationError(
            f"no valid depth in the {c1 - c0}x{r1 - r0} px window at the box centre "
            f"({win.size} px, valid range [{near:.3f}, {far:.3f}] m); the platform may be too "
            "close, too far, or the depth has holes there"
        )
    return float(np.median(valid))


def localize_platform(
    detection: Detection | None,
    frame: RGBDFrame,
    X_WC: ArrayLike | None = None,
    min_confidence: float = 0.5,
    *,
    window_frac: float = 0.3,
    pixel_center_offset: tuple[float, float] = OPENCV_PIXEL_OFFSET,
) -> PlatformEstimate:
    """World position of the platform point at the detected box centre.

    ``detection``: a :class:`~taskctl.perception.detector.Detection` (or None = nothing
    found); its box must be in the frame's pixels. ``X_WC``: camera pose at capture
    (defaults to ``frame.X_WC``). A missing or weak detection (confidence below
    ``min_confidence``) and a window without valid depth raise
    :class:`LocalizationError`: the caller fails, it never guesses.
    """
    conf, box, pose = _check_inputs(detection, frame, X_WC, min_confidence)
    k = frame.intrinsics
    x0, y0, x1, y1 = box
    z = robust_depth(frame.depth, box, window_frac, k.near, k.far)
    u, v = box_image_point(box, pixel_center_offset)
    p_C = pixel_to_camera(u, v, z, k)
    p_W = camera_to_world(p_C, pose)
    return PlatformEstimate(p_W, p_C, z, (u, v), (x0, y0, x1, y1), conf)


def _check_inputs(
    detection: Detection | None, frame: RGBDFrame, X_WC: ArrayLike | None, min_confidence: float,
) -> tuple[float, tuple[float, float, float, float], NDArray[np.float64]]:
    """(confidence, box, X_WC) after the checks both estimators share."""
    if detection is None:
        raise LocalizationError("no platform detected in the camera frame")
    conf = float(detection.confidence)
    if not conf >= min_confidence:
        raise LocalizationError(
            f"platform detection confidence {conf:.3f} is below min_confidence {min_confidence:.3f}"
        )
    pose = X_WC if X_WC is not None else frame.X_WC
    if pose is None:
        raise LocalizationError("no camera pose: the frame has no X_WC and none was given")
    k = frame.intrinsics
    dh, dw = np.asarray(frame.depth).shape[:2]
    if (dw, dh) != (k.width, k.height) or tuple(frame.rgb.shape[:2]) != (dh, dw):
        raise LocalizationError(
            f"frame sizes disagree: rgb {frame.rgb.shape[1]}x{frame.rgb.shape[0]}, depth {dw}x{dh}, "
            f"intrinsics {k.width}x{k.height}; register depth to colour at one resolution"
        )
    x0, y0, x1, y1 = (float(c) for c in detection.box)
    if not all(math.isfinite(c) for c in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise LocalizationError(f"box {(x0, y0, x1, y1)} is empty or not finite")
    return conf, (x0, y0, x1, y1), _check_pose(pose, "X_WC")


def _pixel_window(box: tuple[float, float, float, float], w: int, h: int) -> tuple[int, int, int, int]:
    """Integer pixel window (c0, r0, c1, r1) covered by a pixel-edge box, clipped to the image."""
    x0, y0, x1, y1 = box
    c0, r0 = max(int(math.floor(x0)), 0), max(int(math.floor(y0)), 0)
    c1, r1 = min(int(math.ceil(x1)), w), min(int(math.ceil(y1)), h)
    if c1 <= c0 or r1 <= r0:
        raise LocalizationError(f"box {box} lies outside the {w}x{h} depth image")
    return c0, r0, c1, r1


def _heights(
    depth: NDArray[np.floating[Any]], window: tuple[int, int, int, int], X_WC: NDArray[np.float64],
    k: CameraIntrinsics, pixel_center_offset: tuple[float, float],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """World height z_W (m) of every pixel in ``window`` (NaN where depth is invalid), and validity."""
    c0, r0, c1, r1 = window
    d = np.asarray(depth, dtype=float)[r0:r1, c0:c1]
    valid = np.isfinite(d) & (d >= k.near) & (d <= k.far)
    du, dv = pixel_center_offset
    u = np.arange(c0, c1, dtype=float)[None, :] + du
    v = np.arange(r0, r1, dtype=float)[:, None] + dv
    R, t = X_WC[:3, :3], X_WC[:3, 3]
    # z_W = R[2] . (x_C, y_C, z_C) + t_z with x_C = (u - cx) / fx * d, y_C = (v - cy) / fy * d
    z = (R[2, 0] * (u - k.cx) / k.fx + R[2, 1] * (v - k.cy) / k.fy + R[2, 2]) * d + t[2]
    return np.where(valid, z, np.nan), valid


def top_height(
    depth: NDArray[np.floating[Any]],
    box: tuple[float, float, float, float],
    X_WC: ArrayLike,
    intrinsics: CameraIntrinsics,
    pixel_center_offset: tuple[float, float] = OPENCV_PIXEL_OFFSET,
    *,
    bin_size: float = 1e-3,
    tolerance: float = 2e-3,
) -> float:
    """Height (m, world z) of the dominant horizontal surface seen inside ``box``.

    The heights of all valid depth pixels in the box are histogrammed in ``bin_size`` bins;
    the fullest bin is the plate's top face (it covers most of the box: the mounted gear,
    the peg and bench corners are smaller), refined as the median of the heights within
    ``tolerance`` of it. World z must be the bench normal (the plate lies on the bench).
    """
    T = _check_pose(X_WC, "X_WC")
    d = np.asarray(depth)
    if d.ndim != 2:
        raise LocalizationError(f"depth image must be 2-D (H, W), got shape {d.shape}")
    z, valid = _heights(d, _pixel_window(box, d.shape[1], d.shape[0]), T, intrinsics, pixel_center_offset)
    zs = z[valid]
    if zs.size == 0:
        raise LocalizationError(f"no valid depth inside the box {tuple(round(c, 1) for c in box)}; "
                                "the platform may be too close, too far, or the depth has holes there")
    lo = float(zs.min())
    idx = np.floor((zs - lo) / bin_size).astype(np.int64)
    mode = lo + (int(np.bincount(idx).argmax()) + 0.5) * bin_size
    near = zs[np.abs(zs - mode) <= tolerance + bin_size / 2]
    return float(np.median(near))


def localize_platform_top(
    detection: Detection | None,
    frame: RGBDFrame,
    X_WC: ArrayLike | None = None,
    min_confidence: float = 0.5,
    *,
    pixel_center_offset: tuple[float, float] = OPENCV_PIXEL_OFFSET,
    refine: bool = True,
    margin: float = 0.15,
    below: float = 4e-3,
) -> PlatformEstimate:
    """World position of the centre of the platform's top face (see the module docstring).

    1. ``top_height``: the top face's height from the depth inside the detected box;
    2. ``refine``: the top face's own box = the connected pixels at or above that height
       (less ``below``, m) inside the detected box grown by ``margin`` of its size on each
       side; the side faces and the bench drop out, the gear and peg on the plate stay in
       its outline. Without ``refine`` (or when nothing qualifies) the detected box is used;
    3. the ray through that box's centre (``pixel_center_offset`` convention) meets the
       horizontal plane at the top face's height: that point is ``position_W``.

    Raises :class:`LocalizationError` like :func:`localize_platform`, and when the ray is
    parallel to the plane.
    """
    conf, box, T = _check_inputs(detection, frame, X_WC, min_confidence)
    k = frame.intrinsics
    depth = np.asarray(frame.depth)
    h_top = top_height(depth, box, T, k, pixel_center_offset)
    top_box = box
    if refine:
        x0, y0, x1, y1 = box
        mx, my = margin * (x1 - x0), margin * (y1 - y0)
        win = _pixel_window((x0 - mx, y0 - my, x1 + mx, y1 + my), k.width, k.height)
        z, valid = _heights(depth, win, T, k, pixel_center_offset)
        top = valid & (np.nan_to_num(z, nan=-np.inf) >= h_top - below)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(top.astype(np.uint8), connectivity=8)
        if n > 1:
            # the component with the most pixels inside the detected box
            c0, r0 = win[0], win[1]
            inner = _pixel_window(box, k.width, k.height)
            sub = labels[inner[1] - r0:inner[3] - r0, inner[0] - c0:inner[2] - c0]
            counts = np.bincount(sub.ravel(), minlength=n)
            counts[0] = 0
            best = int(counts.argmax())
            if counts[best] > 0:
                x, y, w, h = (int(v) for v in stats[best, :4])
                top_box = (float(c0 + x), float(r0 + y), float(c0 + x + w), float(r0 + y + h))
    u, v = box_image_point(top_box, pixel_center_offset)
    ray_C = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
    ray_W = T[:3, :3] @ ray_C
    if abs(ray_W[2]) < 1e-6:
        raise LocalizationError("the ray through the box centre is parallel to the platform's top face")
    s = (h_top - T[2, 3]) / ray_W[2]
    if not s > 0:
        raise LocalizationError(f"the platform's top face (z = {h_top * 1e3:.1f} mm) is behind the camera")
    p_C = s * ray_C
    p_W = camera_to_world(p_C, T)
    return PlatformEstimate(p_W, p_C, float(p_C[2]), (u, v), box, conf, top_box, h_top)


def peg_from_platform(platform_position_W: ArrayLike, platform_yaw: float, offset_P: ArrayLike) -> NDArray[np.float64]:
    """Peg position in W: the platform point plus ``offset_P`` (m, platform frame) turned
    by the platform's yaw (rad, about world z)."""
    c, s = math.cos(platform_yaw), math.sin(platform_yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(platform_position_W, dtype=float).reshape(3) + R @ np.asarray(offset_P, dtype=float).reshape(3)
