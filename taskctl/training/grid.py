"""The grid dataset: wrist images recorded on a regular x/y grid about the peg axis.

The paper discretises the plane around the peg into a 30 x 35 grid with a 1 mm pitch and
records one wrist-camera image per grid point; the offline training environment replays
those images. Cell ``(r, c)`` is the held gear displaced from the peg axis by

    x = (c - target_c) * pitch,   y = (r - target_r) * pitch        (world x/y, metres)

so the cell ``target_rc`` is the aligned pose (gear axis on the peg axis).

File format (``.npz``, written by :func:`save_grid`, read by :func:`load_grid`; no pickled
objects anywhere, it loads with ``allow_pickle=False``):

============  ==========================  ==============================================
key           dtype / shape               meaning
============  ==========================  ==============================================
``version``   int64, ()                   format version, currently 1
``images``    uint8, (R, C, H, W, 3)      RGB image recorded at cell (r, c)
``pitch``     float64, ()                 grid pitch in metres (> 0)
``target_rc`` int64, (2,)                 (row, col) of the cell on the peg axis
``meta``      str (unicode), ()           JSON object: config, seed, calibration error,
                                          camera, wall time, ... (free-form, JSON-able)
============  ==========================  ==============================================

Format 2 adds the touch record (optional; a format-1 file, or a grid sampled without touching,
has none of these keys): at every node the robot set the gear down on the peg top under the
policy's push and recorded the bias-removed wrench, and whether the bore dropped over the peg;
a second, finer grid about the target records the same where the 0.15 mm play lives.

=================  =====================  ===========================================
``wrench``         float32, (R, C, 6)     force (N) then torque (N m) at rest under the push
``dropped``        bool, (R, C)           the bore went over the peg when set down there
``fine_images``    uint8, (r, c, H, W, 3) the fine grid's images (centred on the target)
``fine_wrench``    float32, (r, c, 6)     ... its wrenches
``fine_dropped``   bool, (r, c)           ... its drops
``fine_pitch``     float64, ()            the fine grid's pitch (m)
=================  =====================  ===========================================

Before any array is read, its ``.npy`` header is checked: the size it claims must fit the
archive member that holds it and :data:`MAX_ARRAY_BYTES` (a forged header would otherwise
ask numpy for terabytes). Images must be at least :data:`MIN_IMAGE_SIDE` pixels on a side,
the smallest input the alignment CNN (:mod:`taskctl.policy.networks`) can take.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taskctl.core.errors import DatasetError
from taskctl.core.io import atomic_open, load_json

#: Current version of the grid file format (2 adds the optional touch record; 1 still loads).
GRID_FORMAT_VERSION = 2
_TOUCH_KEYS = ("wrench", "dropped", "fine_images", "fine_wrench", "fine_dropped", "fine_pitch")
#: The paper's grid: 30 rows (y) by 35 columns (x), 1 mm pitch.
DEFAULT_ROWS, DEFAULT_COLS = 30, 35
DEFAULT_PITCH = 0.001
DEFAULT_TARGET_RC = (15, 17)

_REQUIRED_KEYS = ("version", "images", "pitch", "target_rc", "meta")
#: Bytes one array of a grid file may claim, and all its arrays together once decompressed
#: (the paper's grid at 320 x 240 is about 0.25 GB): checked from the zip directory before
#: anything is inflated, so a zip bomb is refused at no cost.
MAX_ARRAY_BYTES = 1 << 30
MAX_GRID_BYTES = 1 << 30
#: A member above this size that inflates more than :data:`MAX_RATIO` times is a zip bomb
#: (camera images compress a few times, not hundreds).
RATIO_FROM_BYTES, MAX_RATIO = 64 << 20, 200
#: px: the alignment CNN's three strided convolutions need an image at least this wide and high.
MIN_IMAGE_SIDE = 8


@dataclass
class FineGrid:
    """The touch record of the fine grid about the target: node (i, j) is the gear displaced
    from the peg axis by ((j - c0) * pitch, (i - r0) * pitch), (r0, c0) its centre node."""

    images: np.ndarray  # uint8 (r, c, H, W, 3)
    wrench: np.ndarray  # float32 (r, c, 6)
    dropped: np.ndarray  # bool (r, c)
    pitch: float

    @property
    def centre(self) -> tuple[int, int]:
        return int(self.dropped.shape[0] // 2), int(self.dropped.shape[1] // 2)

    @property
    def half_extent(self) -> float:
        """m: how far from the axis the fine grid reaches (its last node), the smaller axis."""
        r0, c0 = self.centre
        return min(r0, c0) * self.pitch

    def node_of(self, x: float, y: float) -> tuple[int, int] | None:
        """The fine node nearest to offset (x, y) m, or None outside the fine grid."""
        r0, c0 = self.centre
        r, c = int(math.floor(y / self.pitch + 0.5)) + r0, int(math.floor(x / self.pitch + 0.5)) + c0
        if 0 <= r < self.dropped.shape[0] and 0 <= c < self.dropped.shape[1]:
            return r, c
        return None


@dataclass
class GridData:
    """Images recorded on the grid plus the geometry needed to interpret them.

    ``images`` is uint8 ``(n_rows, n_cols, H, W, 3)``; ``pitch`` in metres; ``target_rc``
    the (row, col) of the cell whose centre is the peg axis; ``meta`` JSON-able metadata.
    Construction validates everything and raises :class:`DatasetError`.
    """

    images: np.ndarray
    pitch: float = DEFAULT_PITCH
    target_rc: tuple[int, int] = DEFAULT_TARGET_RC
    meta: dict[str, Any] = field(default_factory=dict)
    wrench: np.ndarray | None = None  # float32 (R, C, 6): the touch record (format 2), or None
    dropped: np.ndarray | None = None  # bool (R, C)
    fine: FineGrid | None = None

    def __post_init__(self) -> None:
        self.target_rc = (int(self.target_rc[0]), int(self.target_rc[1]))
        self.pitch = float(self.pitch)
        _validate(self, "GridData")

    @property
    def touched(self) -> bool:
        """Whether the grid holds the touch record (wrench and drop at every node, a fine grid)."""
        return self.wrench is not None and self.dropped is not None and self.fine is not None

    @property
    def n_rows(self) -> int:
        """Number of rows (the y direction)."""
        return int(self.images.shape[0])

    @property
    def n_cols(self) -> int:
        """Number of columns (the x direction)."""
        return int(self.images.shape[1])

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """(H, W, 3) of one observation."""
        h, w, ch = self.images.shape[2:]
        return int(h), int(w), int(ch)

    def contains(self, r: int, c: int) -> bool:
        """Whether (r, c) is a cell of the grid."""
        return 0 <= r < self.n_rows and 0 <= c < self.n_cols

    def offset_of(self, r: int, c: int) -> tuple[float, float]:
        """Gear offset (x, y) from the peg axis in metres at cell (r, c)."""
        tr, tc = self.target_rc
        return (c - tc) * self.pitch, (r - tr) * self.pitch

    def lattice_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the lattice point nearest to offset (x, y) m, possibly off the grid."""
        tr, tc = self.target_rc
        # A tiny bias keeps exact half-way points deterministic across platforms.
        return int(math.floor(y / self.pitch + 0.5)) + tr, int(math.floor(x / self.pitch + 0.5)) + tc

    def nearest_cell(self, x: float, y: float) -> tuple[int, int] | None:
        """The grid cell nearest to offset (x, y) m, or None if that point is off the grid."""
        r, c = self.lattice_of(x, y)
        return (r, c) if self.contains(r, c) else None

    def start_cells(self) -> list[tuple[int, int]]:
        """Every cell except the target, row-major: the exact evaluation's start set."""
        return [
            (r, c)
            for r in range(self.n_rows)
            for c in range(self.n_cols)
            if (r, c) != self.target_rc
        ]


def _validate(data: GridData, source: str) -> None:
    img = data.images
    if not isinstance(img, np.ndarray):
        raise DatasetError(f"{source}: key 'images': expected a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise DatasetError(f"{source}: key 'images': expected dtype uint8, got {img.dtype}")
    if img.ndim != 5 or img.shape[-1] != 3:
        raise DatasetError(
            f"{source}: key 'images': expected shape (rows, cols, H, W, 3), got {tuple(img.shape)}"
        )
    if min(img.shape[:4]) < 1 or img.shape[0] * img.shape[1] < 2:
        raise DatasetError(
            f"{source}: key 'images': expected at least 2 cells and non-empty images, got {tuple(img.shape)}"
        )
    if min(img.shape[2:4]) < MIN_IMAGE_SIDE:
        raise DatasetError(f"{source}: key 'images': images of {img.shape[3]} x {img.shape[2]} px are smaller than "
                           f"the {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE} px the alignment network takes")
    if not (math.isfinite(data.pitch) and data.pitch > 0):
        raise DatasetError(f"{source}: key 'pitch': expected a finite pitch > 0 m, got {data.pitch!r}")
    r, c = data.target_rc
    if not (0 <= r < img.shape[0] and 0 <= c < img.shape[1]):
        raise DatasetError(
            f"{source}: key 'target_rc': ({r}, {c}) is outside the {img.shape[0]} x {img.shape[1]} grid"
        )
    if not isinstance(data.meta, dict):
        raise DatasetError(f"{source}: key 'meta': expected a JSON object, got {type(data.meta).__name__}")
    _validate_touch(data, source)


def _validate_touch(data: GridData, source: str) -> None:
    have = [data.wrench is not None, data.dropped is not None, data.fine is not None]
    if not any(have):
        return
    if not all(have):
        raise DatasetError(f"{source}: the touch record needs all of {', '.join(_TOUCH_KEYS)}; some are missing")
    assert data.wrench is not None and data.dropped is not None and data.fine is not None
    rc = data.images.shape[:2]
    _check_touch_arrays(source, "", data.wrench, data.dropped, rc)
    f = data.fine
    if f.images.dtype != np.uint8 or f.images.ndim != 5 or f.images.shape[2:] != data.images.shape[2:]:
        raise DatasetError(f"{source}: key 'fine_images': expected uint8 (r, c, {', '.join(map(str, data.images.shape[2:]))}),"
                           f" got {f.images.dtype} {tuple(f.images.shape)}")
    _check_touch_arrays(source, "fine_", f.wrench, f.dropped, f.images.shape[:2])
    if not (math.isfinite(f.pitch) and 0 < f.pitch <= data.pitch):
        raise DatasetError(f"{source}: key 'fine_pitch': expected a pitch > 0 and <= the grid's {data.pitch} m, got {f.pitch!r}")
    if min(f.dropped.shape) < 3 or f.dropped.shape[0] % 2 == 0 or f.dropped.shape[1] % 2 == 0:
        raise DatasetError(f"{source}: key 'fine_dropped': the fine grid needs an odd number (>= 3) of rows and "
                           f"columns about its centre, got {tuple(f.dropped.shape)}")


def _check_touch_arrays(source: str, prefix: str, wrench: np.ndarray, dropped: np.ndarray,
                        rc: tuple[int, ...]) -> None:
    if not isinstance(wrench, np.ndarray) or wrench.dtype != np.float32 or wrench.shape != (*rc, 6):
        raise DatasetError(f"{source}: key '{prefix}wrench': expected float32 {(*rc, 6)}, got "
                           f"{getattr(wrench, 'dtype', type(wrench).__name__)} {getattr(wrench, 'shape', '')}")
    if not np.all(np.isfinite(wrench)):
        raise DatasetError(f"{source}: key '{prefix}wrench': holds NaN or infinite values")
    if not isinstance(dropped, np.ndarray) or dropped.dtype != np.bool_ or dropped.shape != rc:
        raise DatasetError(f"{source}: key '{prefix}dropped': expected bool {rc}, got "
                           f"{getattr(dropped, 'dtype', type(dropped).__name__)} {getattr(dropped, 'shape', '')}")


def save_grid(path: str | Path, data: GridData) -> Path:
    """Write ``data`` to ``path`` (.npz, compressed) atomically; returns the path."""
    p = Path(path)
    _validate(data, str(p))
    try:
        meta_json = json.dumps(data.meta, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{p}: key 'meta': not JSON-serialisable ({exc})") from None
    touch: dict[str, Any] = {}
    if data.touched:
        assert data.wrench is not None and data.dropped is not None and data.fine is not None
        touch = {"wrench": data.wrench, "dropped": data.dropped, "fine_images": np.ascontiguousarray(data.fine.images),
                 "fine_wrench": data.fine.wrench, "fine_dropped": data.fine.dropped,
                 "fine_pitch": np.float64(data.fine.pitch)}
    with atomic_open(p) as fh:
        np.savez_compressed(
            fh,
            version=np.int64(GRID_FORMAT_VERSION if touch else 1),
            images=np.ascontiguousarray(data.images),
            pitch=np.float64(data.pitch),
            target_rc=np.asarray(data.target_rc, dtype=np.int64),
            meta=np.array(meta_json),
            **touch,
        )
    return p


def load_grid(path: str | Path) -> GridData:
    """Load and validate a grid file; any problem is a one-line :class:`DatasetError`."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: grid file not found; record one with `taskctl sample` or fix the path")
    try:
        npz = np.load(p, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise DatasetError(f"{p}: not a readable .npz grid file ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise DatasetError(f"{p}: expected an .npz archive with keys {', '.join(_REQUIRED_KEYS)}, got a single array")
    with npz:
        _check_sizes(npz.zip, p)
        missing = [k for k in _REQUIRED_KEYS if k not in npz.files]
        if missing:
            raise DatasetError(
                f"{p}: missing key(s) {', '.join(missing)}; a grid file holds {', '.join(_REQUIRED_KEYS)}"
            )
        arrays: dict[str, np.ndarray] = {}
        archive = npz.zip
        assert archive is not None  # an open NpzFile has its ZipFile
        present = [k for k in _TOUCH_KEYS if k in npz.files]
        if present and len(present) != len(_TOUCH_KEYS):
            missing_t = [k for k in _TOUCH_KEYS if k not in npz.files]
            raise DatasetError(f"{p}: the touch record is incomplete: missing key(s) {', '.join(missing_t)}")
        for key in (*_REQUIRED_KEYS, *present):
            _check_header(archive, key, p)
            try:
                arrays[key] = npz[key]
            except ValueError as exc:  # object arrays refuse to load without pickle
                raise DatasetError(f"{p}: key {key!r}: cannot load without unpickling ({exc})") from None
            except (zipfile.BadZipFile, OSError, EOFError, KeyError) as exc:
                raise DatasetError(f"{p}: key {key!r}: corrupt data ({exc.__class__.__name__}: {exc})") from None
    version = arrays["version"]
    if version.shape != () or not np.issubdtype(version.dtype, np.integer):
        raise DatasetError(f"{p}: key 'version': expected an integer scalar, got {version.dtype} {version.shape}")
    if int(version) not in (1, GRID_FORMAT_VERSION):
        raise DatasetError(f"{p}: key 'version': format {int(version)} is not supported (expected 1 or {GRID_FORMAT_VERSION})")
    pitch = arrays["pitch"]
    if pitch.shape != () or not np.issubdtype(pitch.dtype, np.floating):
        raise DatasetError(f"{p}: key 'pitch': expected a float scalar in metres, got {pitch.dtype} {pitch.shape}")
    target = arrays["target_rc"]
    if target.shape != (2,) or not np.issubdtype(target.dtype, np.integer):
        raise DatasetError(f"{p}: key 'target_rc': expected 2 integers (row, col), got {target.dtype} {target.shape}")
    meta_arr = arrays["meta"]
    if meta_arr.shape != () or meta_arr.dtype.kind != "U":
        raise DatasetError(f"{p}: key 'meta': expected a JSON string, got {meta_arr.dtype} {meta_arr.shape}")
    try:
        meta = load_json(str(meta_arr))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{p}: key 'meta': malformed JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{p}: key 'meta': expected a JSON object, got {type(meta).__name__}")
    data = GridData.__new__(GridData)
    data.images = arrays["images"]
    data.pitch = float(pitch)
    data.target_rc = (int(target[0]), int(target[1]))
    data.meta = meta
    data.wrench = data.dropped = data.fine = None
    if "wrench" in arrays:
        fp = arrays["fine_pitch"]
        if fp.shape != () or not np.issubdtype(fp.dtype, np.floating):
            raise DatasetError(f"{p}: key 'fine_pitch': expected a float scalar in metres, got {fp.dtype} {fp.shape}")
        data.wrench, data.dropped = arrays["wrench"], arrays["dropped"]
        data.fine = FineGrid(images=arrays["fine_images"], wrench=arrays["fine_wrench"],
                             dropped=arrays["fine_dropped"], pitch=float(fp))
    _validate(data, str(p))
    return data


def _check_sizes(archive: zipfile.ZipFile | None, p: Path) -> None:
    """Refuse a grid whose members would inflate past :data:`MAX_GRID_BYTES` in all, or one of
    them by more than :data:`MAX_RATIO` times (the zip directory's sizes: zipfile reads no more
    than a member's stated size)."""
    assert archive is not None
    infos = archive.infolist()
    total = sum(i.file_size for i in infos)
    if total > MAX_GRID_BYTES:
        raise DatasetError(f"{p}: would inflate to {total} bytes, more than the {MAX_GRID_BYTES} a grid file may "
                           "hold; the file is corrupt or a zip bomb")
    for i in infos:
        if i.file_size > RATIO_FROM_BYTES and i.file_size > MAX_RATIO * max(1, i.compress_size):
            raise DatasetError(f"{p}: member {i.filename!r} inflates {i.file_size // max(1, i.compress_size)} "
                               f"times (more than {MAX_RATIO}); the file is a zip bomb")


def _check_header(archive: zipfile.ZipFile, key: str, p: Path) -> None:
    """Refuse an array whose ``.npy`` header claims more bytes than its member holds or than
    :data:`MAX_ARRAY_BYTES`, before numpy allocates them."""
    name = key + ".npy"
    try:
        info = archive.getinfo(name)
        with archive.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _fortran, dtype = read(fh)
            header = fh.tell()
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise DatasetError(f"{p}: key {key!r}: unreadable array header ({exc.__class__.__name__}: {exc})") from None
    if dtype.hasobject:
        raise DatasetError(f"{p}: key {key!r}: cannot load without unpickling (it holds Python objects); "
                           "a grid file holds plain arrays only")
    claimed = math.prod(int(n) for n in shape) * dtype.itemsize
    if claimed > MAX_ARRAY_BYTES or claimed > info.file_size - header:
        raise DatasetError(f"{p}: key {key!r}: the header claims {tuple(shape)} {dtype} ({claimed} bytes) but the "
                           f"file holds {max(0, info.file_size - header)} bytes for it (limit {MAX_ARRAY_BYTES}); "
                           "the file is corrupt or forged")


def make_synthetic_grid(
    *,
    n_rows: int = DEFAULT_ROWS,
    n_cols: int = DEFAULT_COLS,
    image_size: int = 64,
    px_per_cell: int = 1,
    target_rc: tuple[int, int] | None = None,
    pitch: float = DEFAULT_PITCH,
    seed: int = 0,
) -> GridData:
    """A procedural stand-in grid for tests and benchmarks (not a recording).

    Each image is a window of one seeded canvas (smooth random colour texture plus a few
    dark discs, like a textured platform with a peg) shifted by ``px_per_cell`` pixels per
    cell, so neighbouring cells differ and the image encodes the offset. The camera moves
    with the gear: a gear offset of +x shifts the scene by -x in the image.
    """
    import cv2

    if image_size < 8 or px_per_cell < 1:
        raise ValueError("image_size must be >= 8 and px_per_cell >= 1")
    rng = np.random.default_rng(seed)
    ch = image_size + (n_rows - 1) * px_per_cell
    cw = image_size + (n_cols - 1) * px_per_cell
    coarse = rng.uniform(0, 255, size=(max(ch // 6, 2), max(cw // 6, 2), 3)).astype(np.float32)
    canvas: np.ndarray = cv2.resize(coarse, (cw, ch), interpolation=cv2.INTER_CUBIC)
    canvas = canvas + rng.normal(0.0, 12.0, size=canvas.shape).astype(np.float32)
    for _ in range(4):
        centre = (int(rng.integers(0, cw)), int(rng.integers(0, ch)))
        radius = int(rng.integers(max(image_size // 10, 2), max(image_size // 5, 3)))
        colour = tuple(float(v) for v in rng.uniform(0, 60, size=3))
        cv2.circle(canvas, centre, radius, colour, thickness=-1)
    canvas_u8 = np.asarray(np.clip(canvas, 0, 255), dtype=np.uint8)
    images = np.empty((n_rows, n_cols, image_size, image_size, 3), dtype=np.uint8)
    for r in range(n_rows):
        for c in range(n_cols):
            y0, x0 = r * px_per_cell, c * px_per_cell
            images[r, c] = canvas_u8[y0 : y0 + image_size, x0 : x0 + image_size]
    if target_rc is None:
        target_rc = (n_rows // 2, n_cols // 2)
    meta = {
        "source": "synthetic",
        "generator": "taskctl.training.grid.make_synthetic_grid",
        "seed": seed,
        "image_size": image_size,
        "px_per_cell": px_per_cell,
    }
    return GridData(images=images, pitch=pitch, target_rc=target_rc, meta=meta)
