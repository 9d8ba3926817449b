"""File output that a crash, a full disk or a careless path cannot turn into a half-written result.

:func:`atomic_open` writes a regular file as a uniquely named temporary file beside it,
fsyncs it and renames it over the target, so a reader sees the whole old file or the whole
new one. A target that is not a regular file is never replaced: a symlink is followed (the
link stays, the file it points to is replaced), a device or FIFO is written in place
(``--summary /dev/stdout``), a folder or socket is refused. A failed write (disk full, I/O
error) removes the temporary file and raises :class:`~taskctl.core.errors.OutputError` (exit 1).

:func:`check_output` is called by every command for each output path before any work:
a folder where a file is wanted, a file where a folder is wanted, a folder that cannot be
written, a parent that cannot be created are a one-line :class:`ConfigError` (exit 2).
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from taskctl.core.errors import ConfigError, OutputError

#: Files appear readable by all, as a plain ``open()`` under the usual umask makes them
#: (mkstemp creates 0600, which would hide results, data and models from other users).
FILE_MODE = 0o644

_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _why(exc: OSError) -> str:
    if exc.errno in _FULL:
        return f"the disk is full or the file too large ({exc.strerror})"
    return exc.strerror or type(exc).__name__


def _kind(path: Path) -> str:
    """``missing``, ``file``, ``device`` (character/block), ``fifo``, ``dir`` or ``other`` (follows symlinks)."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return "missing"
    except OSError:
        return "other"
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device"
    if stat.S_ISFIFO(mode):
        return "fifo"
    return "dir" if stat.S_ISDIR(mode) else "other"


@contextmanager
def _in_place(path: Path, kind: str) -> Iterator[BinaryIO]:
    """Write straight into a device or FIFO (nothing to rename; a FIFO needs a reader)."""
    flags = os.O_WRONLY | (os.O_NONBLOCK if kind == "fifo" else 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise OutputError(f"{path}: a FIFO with no reader; start the reader first") from None
        raise OutputError(f"{path}: cannot write: {_why(exc)}") from None
    if kind == "fifo":
        os.set_blocking(fd, True)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {_why(exc)}") from None


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file handle whose content appears at ``path`` whole when the block ends,
    or not at all if it raises (the temporary file beside it is removed); see the module doc."""
    p = Path(path)
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    kind = _kind(target)
    if kind in ("device", "fifo"):
        with _in_place(target, kind) as fh:
            yield fh
        return
    if kind in ("dir", "other"):
        raise ConfigError(f"{p}: is {'a folder' if kind == 'dir' else 'not a regular file'}; give a file name")
    tmp: str | None = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), FILE_MODE)  # on the descriptor: a name could be swapped for a link
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        tmp = None
        _fsync_dir(target.parent)
    except OSError as exc:
        raise OutputError(f"{p}: cannot write: {_why(exc)}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (best effort: some filesystems refuse to fsync a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_open(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        x = float(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None  # JSON has no NaN or infinity; readers of other languages reject them
    return x


def json_text(data: Any, indent: int | None = 2, sort_keys: bool = False) -> str:
    """``data`` as strict JSON (numpy values converted, NaN and infinities as null)."""
    return json.dumps(_jsonable(data), indent=indent, sort_keys=sort_keys, allow_nan=False)


def write_json(path: str | Path, data: Any) -> Path:
    """Pretty, strict JSON (see :func:`json_text`), written atomically."""
    return atomic_write_text(path, json_text(data) + "\n")


def _probe(folder: Path) -> str:
    """Why a file cannot be created in the existing ``folder`` ("" if it can): a real try,
    since permission bits say nothing to root and nothing about read-only mounts."""
    try:
        fd, name = tempfile.mkstemp(prefix=".taskctl-probe.", dir=folder)
    except OSError as exc:
        return _why(exc)
    os.close(fd)
    os.unlink(name)
    return ""


def check_output(path: str | Path, flag: str, *, folder: bool = False) -> Path:
    """Check, before any work, that ``path`` can be written as a file (or, with ``folder``, as a
    folder to write into); raise a one-line :class:`ConfigError` naming ``flag`` if not."""
    p = Path(path)
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    kind = _kind(target)
    where = f"{flag} {p}"
    if folder:
        if kind == "dir":
            why = _probe(target)
            if why:
                raise ConfigError(f"{where}: cannot write into this folder ({why})")
            return p
        if kind != "missing":
            raise ConfigError(f"{where}: exists and is not a folder; give a folder")
    elif kind == "dir":
        raise ConfigError(f"{where}: is a folder; give a file name")
    elif kind in ("device", "fifo"):
        if not os.access(target, os.W_OK):
            raise ConfigError(f"{where}: not writable")
        return p
    elif kind == "other":
        raise ConfigError(f"{where}: not a regular file, device or FIFO; give a file name")
    ancestor = target.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        if ancestor.is_symlink():  # a dangling link in the way
            raise ConfigError(f"{where}: cannot create {ancestor} (a broken symlink)")
        ancestor = ancestor.parent
    if _kind(ancestor) != "dir":
        raise ConfigError(f"{where}: cannot create it: {ancestor} is not a folder")
    why = _probe(ancestor)
    if why:
        raise ConfigError(f"{where}: cannot write in {ancestor} ({why})")
    return p


def regular_target(path: str | Path, flag: str) -> Path:
    """The file a writer that renames into place (the tick log) may use for ``path``: its
    symlink's target (so the link stays), never a device or FIFO (which a rename would replace)."""
    p = Path(path)
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    if _kind(target) in ("device", "fifo"):
        raise ConfigError(f"{flag} {p}: a device or FIFO; this output is renamed into place, give a file name")
    return target


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def _remove_planted(path: Path, what: str) -> None:
    """Remove what is at ``path`` if it is a symlink (never followed: the link goes, its target
    stays) or a file of ours with other hard links; refuse anything else but a plain file."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode) or (stat.S_ISREG(st.st_mode) and st.st_nlink > 1):
        os.unlink(path)
    elif not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{path}: the {what} is in the way and is not a regular file; remove it")


def create_exclusive(path: str | Path, what: str = "temporary file") -> int:
    """A write-only descriptor of a new regular file at ``path``, created with ``O_EXCL`` and
    ``O_NOFOLLOW`` (a stale file or a planted symlink is removed first, never written through);
    for the writers whose temporary name others rely on (the tick log's ``<log>.tmp``)."""
    p = Path(path)
    for _ in range(3):
        _remove_planted(p, what)
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass
        try:
            return os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, FILE_MODE)
        except FileExistsError:
            continue  # planted again between the unlink and the open: try once more
    raise ConfigError(f"{p}: something keeps replacing the {what}; is another process writing this folder?")


def open_append(path: str | Path, what: str) -> int:
    """An append descriptor of the regular file ``path`` (created if missing), never through
    a symlink: a link (or a FIFO, a device) there is a one-line :class:`ConfigError`."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_APPEND | os.O_CREAT | _NOFOLLOW | _CLOEXEC | os.O_NONBLOCK, FILE_MODE)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ConfigError(f"{p}: the {what} is a symlink; it is never written through (remove it)") from None
        raise OutputError(f"{p}: cannot write: {_why(exc)}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink > 1:
        os.close(fd)
        raise ConfigError(f"{p}: the {what} is not a plain file (a FIFO, a device or a hard link); remove it")
    os.set_blocking(fd, True)
    return fd


def _open_lock(lock: Path, flag: str) -> int:
    """The lock file's descriptor: opened with ``O_NOFOLLOW``, never a symlink's target, a
    hard-linked file or anything but a regular file (those are removed and a new one made)."""
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | _NOFOLLOW | _CLOEXEC | os.O_NONBLOCK, FILE_MODE)
        except OSError as exc:
            if exc.errno != errno.ELOOP:
                raise ConfigError(f"{flag}: cannot create the lock {lock} ({_why(exc)})") from None
            _remove_planted(lock, "lock file")
            continue
        st = os.fstat(fd)
        if stat.S_ISREG(st.st_mode) and st.st_nlink == 1:
            os.set_blocking(fd, True)
            return fd
        os.close(fd)
        _remove_planted(lock, "lock file")
    raise ConfigError(f"{flag}: something keeps replacing the lock {lock}; is another process writing this folder?")


@contextmanager
def output_lock(path: str | Path, flag: str) -> Iterator[None]:
    """Hold an exclusive lock on output ``path`` for the block, so that two processes never
    write the same file at once; the second is refused with a one-line ConfigError.

    The lock is ``.<name>.lock`` beside ``path`` (an flock, released if the process dies),
    removed on the way out; a lock file replaced under us is detected and taken afresh.
    """
    import fcntl

    p = Path(path)
    lock = p.with_name(f".{p.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = _open_lock(lock, flag)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode("ascii", "replace").strip()
            os.close(fd)
            holder = holder if holder.isdigit() else ""
            raise ConfigError(f"{flag} {p}: another taskctl process{' (pid ' + holder + ')' if holder else ''} "
                              "is writing this file; wait for it or choose another path") from None
        try:
            now = os.lstat(lock)
            same = now.st_ino == os.fstat(fd).st_ino and stat.S_ISREG(now.st_mode)
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed it between our open and our lock: take the new one
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        try:
            os.unlink(lock)
        finally:
            os.close(fd)


#: Caps on what taskctl reads (docs/limits.md): a model manifest, a model's weights file
#: (a policy manifest's ``weights.bytes`` is checked too), a tick log read whole by ``view``.
MAX_MANIFEST_BYTES = 1 << 20
MAX_WEIGHTS_BYTES = 256 << 20
MAX_LOG_BYTES = 1 << 30
#: JSON nesting taskctl reads (manifests, a grid's meta, tick-log lines): deeper is refused.
MAX_JSON_DEPTH = 64


def open_regular(path: str | Path, cap: int | None, what: str, error: type[Exception] = ConfigError) -> BinaryIO:
    """``path`` opened for reading once known to be a regular file of at most ``cap`` bytes:
    opened non-blocking (a FIFO's open does not wait for a writer), then checked on the
    descriptor (``fstat``), so a FIFO, a device such as ``/dev/zero`` behind a link or a huge
    sparse file is one line of ``error`` before a byte is read."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | _CLOEXEC)
    except FileNotFoundError:
        raise error(f"{p}: the {what} is missing") from None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({_why(exc)})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise error(f"{p}: the {what} is not a regular file (a folder, FIFO, socket or device); give a file")
    if cap is not None and st.st_size > cap:
        os.close(fd)
        raise error(f"{p}: the {what} is {st.st_size} bytes, more than the {cap} allowed")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def read_bounded(path: str | Path, cap: int, what: str, error: type[Exception] = ConfigError) -> bytes:
    """The bytes of regular file ``path``, at most ``cap`` (see :func:`open_regular`; a file that
    grows past ``cap`` while read is refused too)."""
    with open_regular(path, cap, what, error) as fh:
        try:
            data = fh.read(cap + 1)
        except OSError as exc:
            raise error(f"{path}: cannot read the {what} ({_why(exc)})") from None
    if len(data) > cap:
        raise error(f"{path}: the {what} is more than the {cap} bytes allowed")
    return data


def json_depth(value: Any) -> int:
    """How deeply ``value``'s lists and objects nest (iteratively: no recursion limit)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = list(v.values())
        if isinstance(v, list):
            deepest = max(deepest, d)
            stack.extend((c, d + 1) for c in v if isinstance(c, dict | list))
    return deepest


def load_json(text: str | bytes, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads`` that refuses nesting deeper than ``max_depth`` with a
    :class:`json.JSONDecodeError` (what callers already catch), never a RecursionError."""
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    try:
        value = json.loads(text)
    except RecursionError:
        raise json.JSONDecodeError(f"nested deeper than {max_depth} levels", text, 0) from None
    if isinstance(value, dict | list) and json_depth(value) > max_depth:
        raise json.JSONDecodeError(f"nested deeper than {max_depth} levels", text, 0)
    return value


def sha256_file(path: str | Path, cap: int | None = None, what: str = "file") -> str:
    """Hex sha256 of a regular file's bytes (model manifests record it); a FIFO, a device or a
    file over ``cap`` bytes is a one-line :class:`ConfigError` (see :func:`open_regular`)."""
    import hashlib

    h = hashlib.sha256()
    with open_regular(path, cap, what) as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: torch dtype name -> safetensors dtype tag, for the tensors the product writes.
_SAFETENSORS_DTYPES = {"float32": "F32", "float64": "F64", "float16": "F16", "int64": "I64", "int32": "I32",
                       "int16": "I16", "int8": "I8", "uint8": "U8", "bool": "BOOL"}


def safetensors_bytes(tensors: dict[str, Any], metadata: dict[str, str] | None = None) -> bytes:
    """``tensors`` (name -> torch tensor) as a safetensors file, byte for byte the same for the
    same tensors and metadata: names sorted, the header's JSON keys sorted, the data in name
    order, the header padded with spaces to 8 bytes (the format's rule). The library's own
    writer orders the metadata by a hash map, so two exports of one model differed in bytes
    (and sha256) though their tensors were identical."""
    header: dict[str, Any] = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in sorted(metadata.items())}
    chunks, offset = [], 0
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        tag = _SAFETENSORS_DTYPES.get(str(t.dtype).removeprefix("torch."))
        if tag is None:
            raise ValueError(f"safetensors_bytes: tensor {name!r} has dtype {t.dtype}, not one of "
                             f"{', '.join(_SAFETENSORS_DTYPES)}")
        a = t.numpy()
        raw = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {"dtype": tag, "shape": list(t.shape), "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + b"".join(chunks)
