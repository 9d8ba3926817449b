"""Synthetic renders of the real cell: labels match the projected platform; the shipped
detector finds the platform in a fresh render."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.scene import SceneConfig
from taskctl.cli import main
from taskctl.models import resolve
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.perception.metrics import iou
from taskctl.training.dataset import box_from_mask, load_dataset, read_dataset_info
from taskctl.training.synth import CellRenderer, SynthConfig, split_indices, synthesize

TINY = SynthConfig(count=6, seed=5, val_frac=0.34, width=160, height=120, empty_frac=0.0, occlusion_prob=0.0)


def projected_platform_box(X_WP: np.ndarray, X_WC: np.ndarray, renderer: CellRenderer) -> tuple[float, ...]:
    """Pixel-edge box of the plate's 8 corners projected with the intrinsics, clipped to the image."""
    sx, sy, sz = renderer.plat.size
    corners = np.array([[x, y, z, 1.0] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (-sz, 0.0)]).T
    pc = (np.linalg.inv(X_WC) @ X_WP @ corners)[:3]
    K = renderer.K
    u = K.fx * pc[0] / pc[2] + K.cx
    v = K.fy * pc[1] / pc[2] + K.cy
    du, dv = K.pixel_offset
    # image point (u, v) lies in pixel (u - du, v - dv); its edge coordinates add 0.5
    x, y = u - du + 0.5, v - dv + 0.5
    return (max(0.0, x.min()), max(0.0, y.min()), min(K.width, x.max()), min(K.height, y.max()))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "data"
    synthesize(TINY, out, progress=False)
    return out


def test_tiny_dataset_is_complete_and_split(tiny: Path) -> None:
    info = read_dataset_info(tiny)
    assert info["image_size"] == {"width": 160, "height": 120}
    assert info["count"] == {"train": 4, "val": 2}
    assert (tiny / "contact_sheet.png").stat().st_size > 0
    for split in ("train", "val"):
        images, boxes = load_dataset(tiny, split)
        assert images.shape[1:] == (120, 160, 3)
        assert np.isfinite(boxes).all()  # empty_frac 0: every image shows the platform
    assert sorted(split_indices(6, 0.34, 5).values()).count("val") == 2


def test_labels_match_the_projected_platform(tiny: Path) -> None:
    split_of = split_indices(TINY.count, TINY.val_frac, TINY.seed)
    with CellRenderer(TINY) as r:
        for i in range(TINY.count):
            s = r.render(i)  # deterministic: the same sample synthesize wrote
            assert s.box is not None
            proj = projected_platform_box(s.X_WP, s.X_WC, r)
            # every edge within a pixel (the mask is quantised to whole pixels)
            assert np.abs(np.subtract(s.box, proj)).max() <= 1.0, (i, s.box, proj)
            assert iou(s.box, proj) > 0.95
            assert s.box == box_from_mask(s.mask)
            # what is on disk is this sample
            _, boxes = load_dataset(tiny, split_of[i])
            names = sorted(k for k, v in split_of.items() if v == split_of[i])
            assert np.allclose(boxes[names.index(i)], s.box, atol=0.01)


def test_renders_are_deterministic_and_randomised() -> None:
    cfg = SynthConfig(count=3, seed=9, width=160, height=120)
    with CellRenderer(cfg) as r:
        a, b, a2 = r.render(0), r.render(1), r.render(0)
    assert np.array_equal(a.rgb, a2.rgb) and a.box == a2.box
    assert not np.array_equal(a.X_WP, b.X_WP) and not np.array_equal(a.X_WC, b.X_WC)


def test_synth_cli_writes_a_dataset_and_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d"
    argv = ["synth", "--out", str(out), "--count", "3", "--seed", "2", "--width", "160", "--height", "120",
            "--no-progress"]
    assert main(argv) == 0
    assert read_dataset_info(out)["count"]["train"] + read_dataset_info(out)["count"]["val"] == 3
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds a dataset" in err[0]


def test_shipped_detector_finds_the_platform_in_a_fresh_render() -> None:
    from taskctl.perception.detector import YoloDetector

    det = YoloDetector(resolve("models/detector"))
    system = PybulletSystem(BackendConfig(scene=SceneConfig(seed=424242)))
    system.configure()
    system.activate()
    try:
        robot = RobotMotion(system)
        q = robot.solve(tool_down((0.57, 0.08, 0.36), 0.0))
        system.set_arm(q)
        frame = system.camera.capture()
        assert frame is not None and frame.X_WC is not None
        _, _, seg = system.render(frame.X_WC, frame.intrinsics, segmentation=True)
        assert seg is not None
        truth = box_from_mask(np.isin(seg, system.cell.platform_bodies))
        assert truth is not None
        d = det.predict(frame.rgb)
        assert d is not None and iou(d.box, truth) >= 0.5, (d, truth)
    finally:
        system.shutdown()
