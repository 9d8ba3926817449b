"""Grid file format: round trip, validation of malformed files, cell geometry."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from taskctl.core.errors import DatasetError
from taskctl.training.grid import GridData, load_grid, make_synthetic_grid, save_grid


def _write(path: Path, **arrays: object) -> Path:
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


def _good_arrays(grid: GridData) -> dict[str, object]:
    return {
        "version": np.int64(1),
        "images": grid.images,
        "pitch": np.float64(grid.pitch),
        "target_rc": np.asarray(grid.target_rc, dtype=np.int64),
        "meta": np.array(json.dumps(grid.meta)),
    }


def test_round_trip(small_grid: GridData, tmp_path: Path) -> None:
    meta = {"config": {"a": 1}, "seed": 7, "calibration_error_mm": [0.1, -0.2], "camera": "d415", "wall_time_s": 12.5}
    data = GridData(images=small_grid.images, pitch=0.001, target_rc=(2, 4), meta=meta)
    path = save_grid(tmp_path / "sub" / "g.npz", data)
    assert path.is_file() and not list(path.parent.glob("*.tmp"))
    back = load_grid(path)
    assert back.images.dtype == np.uint8 and np.array_equal(back.images, data.images)
    assert back.pitch == 0.001 and back.target_rc == (2, 4) and back.meta == meta
    assert (back.n_rows, back.n_cols, back.image_shape) == (6, 7, (32, 32, 3))
    # Loads without pickle: every stored array is a plain dtype.
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


def test_paper_defaults() -> None:
    g = make_synthetic_grid(image_size=8)
    assert (g.n_rows, g.n_cols, g.pitch, g.target_rc) == (30, 35, 0.001, (15, 17))


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"images": None}, "missing key(s) images"),
        ({"meta": None}, "missing key(s) meta"),
        ({"images": "float"}, "key 'images': expected dtype uint8"),
        ({"images": "4d"}, "key 'images': expected shape (rows, cols, H, W, 3)"),
        ({"images": "rgba"}, "key 'images': expected shape (rows, cols, H, W, 3)"),
        ({"target_rc": np.asarray([6, 0], dtype=np.int64)}, "key 'target_rc': (6, 0) is outside the 6 x 7 grid"),
        ({"target_rc": np.asarray([1.0, 2.0])}, "key 'target_rc': expected 2 integers"),
        ({"pitch": np.float64(-0.001)}, "key 'pitch': expected a finite pitch > 0"),
        ({"pitch": np.int64(1)}, "key 'pitch': expected a float scalar"),
        ({"meta": np.array("{not json")}, "key 'meta': malformed JSON"),
        ({"meta": np.array("[1, 2]")}, "key 'meta': expected a JSON object"),
        ({"version": np.int64(99)}, "key 'version': format 99 is not supported"),
        ({"meta": np.array([{"a": 1}], dtype=object)}, "key 'meta': cannot load without unpickling"),
    ],
)
def test_malformed_files(small_grid: GridData, tmp_path: Path, change: dict[str, object], needle: str) -> None:
    arrays = _good_arrays(small_grid)
    for key, value in change.items():
        if value is None:
            del arrays[key]
        elif isinstance(value, str) and value == "float":
            arrays[key] = small_grid.images.astype(np.float32)
        elif isinstance(value, str) and value == "4d":
            arrays[key] = small_grid.images[0]
        elif isinstance(value, str) and value == "rgba":
            arrays[key] = np.zeros((6, 7, 32, 32, 4), dtype=np.uint8)
        else:
            arrays[key] = value
    path = _write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetError) as err:
        load_grid(path)
    msg = str(err.value)
    assert needle in msg and str(path) in msg and "\n" not in msg


def test_corrupt_and_missing_files(small_grid: GridData, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="grid file not found"):
        load_grid(tmp_path / "nope.npz")
    good = save_grid(tmp_path / "good.npz", small_grid)
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match="truncated.npz"):
        load_grid(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04" + bytes(range(256)) * 4)
    with pytest.raises(DatasetError, match="garbage.npz"):
        load_grid(garbage)
    single = tmp_path / "single.npy"
    np.save(single, small_grid.images)
    with pytest.raises(DatasetError, match="single array"):
        load_grid(single)
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps({"images": small_grid.images}))
    with pytest.raises(DatasetError, match="pickled.npz"):
        load_grid(pickled)


def test_constructor_validates(small_grid: GridData) -> None:
    with pytest.raises(DatasetError, match="target_rc"):
        GridData(images=small_grid.images, target_rc=(0, 7))
    with pytest.raises(DatasetError, match="uint8"):
        GridData(images=small_grid.images.astype(np.int16))


def test_offsets_and_nearest_cell(small_grid: GridData) -> None:
    g = small_grid  # target (3, 3), 6 x 7, pitch 1 mm
    assert g.target_rc == (3, 3)
    assert g.offset_of(3, 3) == (0.0, 0.0)
    x, y = g.offset_of(5, 0)
    assert x == pytest.approx(-0.003) and y == pytest.approx(0.002)
    for r in range(g.n_rows):
        for c in range(g.n_cols):
            assert g.nearest_cell(*g.offset_of(r, c)) == (r, c)
    assert g.nearest_cell(0.00049, -0.00049) == (3, 3)
    assert g.nearest_cell(0.00051, 0.0) == (3, 4)
    assert g.nearest_cell(-0.0031, 0.0024) == (5, 0)
    assert g.nearest_cell(-0.0036, 0.0) is None  # nearest lattice column -1
    assert g.nearest_cell(0.0, 0.0026) is None  # nearest lattice row 6
    assert g.nearest_cell(0.0034, -0.0034) == (0, 6)
    assert len(g.start_cells()) == 41 and (3, 3) not in g.start_cells()


def test_synthetic_images_encode_position(small_grid: GridData) -> None:
    imgs = small_grid.images.astype(np.int32)
    # Neighbouring cells differ, and the image at (r, c+1) is the image at (r, c) shifted by a pixel.
    assert np.abs(imgs[2, 3] - imgs[2, 4]).mean() > 3.0
    assert np.array_equal(imgs[2, 4][:, :-1], imgs[2, 3][:, 1:])
