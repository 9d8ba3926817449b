"""Procedural assets for the simulated cell, generated once per process into a cache dir.

Nothing is downloaded: the platform's printed pattern and the gear meshes are made here,
deterministically from their parameters, and written as PNG / OBJ files that the backends load.
"""

from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from hw.cell import gears
from taskctl.core.errors import ConfigError

#: The gear meshes depend on the geometry code as well as on the spec: key the cache on both.
_GEARS_CODE = hashlib.sha1(Path(gears.__file__).read_bytes()).hexdigest()[:12]


def cache_dir() -> Path:
    """The mesh and texture cache: ``$TASKCTL_ASSET_CACHE``, else ``<tmp>/taskctl-assets-<uid>``.

    The folder must belong to this user and be writable by no one else (it is made 0700),
    or anyone could plant a link or a forged mesh in it; otherwise a one-line ConfigError.
    """
    d = Path(os.environ.get("TASKCTL_ASSET_CACHE") or Path(tempfile.gettempdir()) / f"taskctl-assets-{os.geteuid()}")
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = os.lstat(d)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o022:
        raise ConfigError(f"asset cache {d}: not a folder of this user's that only it can write "
                          "(owner, mode or a symlink); remove it or set TASKCTL_ASSET_CACHE")
    return d


def _atomic_write(path: Path, write: Callable[[str], object]) -> None:
    """``write(name)`` into a new, uniquely named file beside ``path`` (mkstemp: O_EXCL), then renamed."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def pattern_texture(seed: int, size: int = 512) -> Path:
    """An irregular printed pattern (blobs, strokes, marks) for the platform top.

    The paper's limitation: a plain surface gives the policy nothing to localise by, so
    the platform carries a non-repeating pattern, as its authors suggest.
    """
    path = cache_dir() / f"pattern_{seed}_{size}.png"
    if path.exists():
        return path
    rng = np.random.default_rng(seed)
    img = np.full((size, size, 3), 215, np.uint8)
    img[:] = rng.integers(185, 235, 3)
    for _ in range(40):  # soft blobs
        c = tuple(int(v) for v in rng.integers(0, size, 2))
        ax = tuple(int(v) for v in rng.integers(size // 40, size // 8, 2))
        col = tuple(int(v) for v in rng.integers(30, 220, 3))
        cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
    for _ in range(60):  # strokes
        p0 = tuple(int(v) for v in rng.integers(0, size, 2))
        p1 = tuple(int(v) for v in (np.array(p0) + rng.integers(-size // 5, size // 5, 2)))
        col = tuple(int(v) for v in rng.integers(0, 255, 3))
        cv2.line(img, p0, p1, col, int(rng.integers(2, 9)), cv2.LINE_AA)
    for _ in range(50):  # small marks
        c = tuple(int(v) for v in rng.integers(0, size, 2))
        col = tuple(int(v) for v in rng.integers(0, 255, 3))
        cv2.circle(img, c, int(rng.integers(3, 12)), col, -1, cv2.LINE_AA)
    _atomic_write(path, lambda f: cv2.imwrite(f, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)))
    return path


def solid_texture(rgb: tuple[int, int, int], noise: float, seed: int, size: int = 64) -> Path:
    """A flat colour with a little grain (bench, tray), for domain randomisation."""
    key = hashlib.sha1(f"{rgb}{noise:.3f}{seed}{size}".encode()).hexdigest()[:12]
    path = cache_dir() / f"solid_{key}.png"
    if path.exists():
        return path
    rng = np.random.default_rng(seed)
    img = np.clip(np.array(rgb, float) + rng.normal(0, noise, (size, size, 3)), 0, 255).astype(np.uint8)
    _atomic_write(path, lambda f: cv2.imwrite(f, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)))
    return path


def gear_obj(spec: gears.GearSpec) -> Path:
    key = hashlib.sha1(f"{_GEARS_CODE}{spec!r}".encode()).hexdigest()[:12]
    path = cache_dir() / f"gear_{spec.teeth}_{key}.obj"
    if path.exists():
        return path
    verts, faces = gears.visual_mesh(spec)
    _atomic_write(path, lambda f: gears.write_obj(f, verts, faces))
    return path


def gear_collision_obj(spec: gears.GearSpec, shrink: float) -> Path:
    """The gear's convex pieces (hub segments and teeth), shrunk by the collision margin."""
    key = hashlib.sha1(f"{_GEARS_CODE}{spec!r}{shrink:.9f}".encode()).hexdigest()[:12]
    path = cache_dir() / f"gear_{spec.teeth}_{key}_collision.obj"
    if path.exists():
        return path
    pieces = gears.collision_pieces(spec, shrink=shrink)
    _atomic_write(path, lambda f: gears.write_convex_pieces_obj(f, pieces))
    return path


def mesh_obj(name: str, verts: np.ndarray, faces: np.ndarray) -> Path:
    """A triangle mesh as an OBJ file in the cache, keyed on ``name`` and its content."""
    key = hashlib.sha1(verts.tobytes() + faces.tobytes()).hexdigest()[:12]
    path = cache_dir() / f"{name}_{key}.obj"
    if not path.exists():
        _atomic_write(path, lambda f: gears.write_obj(f, verts, faces))
    return path
