"""Checks every verb runs on its flags before any work: integer ranges and output paths.

A bad value is one :class:`~taskctl.core.errors.ConfigError` line naming the flag (exit 2), so a
run never gets as far as loading a model or starting the simulator with an output it
cannot write or a seed numpy refuses.
"""

from __future__ import annotations

from pathlib import Path

from taskctl.core.config import MAX_INT
from taskctl.core.errors import ConfigError
from taskctl.core.io import check_output

#: The largest value each count flag takes (the keyword as in :func:`ints`); a flag not named
#: here is bounded by MAX_INT only (seeds). Large enough for any study, small enough that a
#: typo (``--starts 1000000000``) is one line, not gigabytes of start points.
LIMITS: dict[str, int] = {
    "starts": 100_000, "perturb_starts": 100_000, "pipeline_seeds": 10_000, "max_trials": 10_000_000,
    "scenes": 100_000, "seeds": 10_000, "workers": 256, "threads": 256, "n": 10_000_000, "count": 1_000_000,
    "width": 4096, "height": 4096, "train": 1_000_000, "val": 1_000_000, "steps": 1_000_000_000,
}


def ints(**flags: tuple[int | None, int]) -> None:
    """``flag=(value, minimum)``: each value that is given lies in [minimum, LIMITS.get(flag, MAX_INT)].

    The flag's name is the keyword with ``_`` as ``-`` (``max_trials`` -> ``--max-trials``).
    """
    for key, (value, low) in flags.items():
        if value is None:
            continue
        high = LIMITS.get(key, MAX_INT)
        if not low <= value <= high:
            flag = "--" + key.replace("_", "-")
            raise ConfigError(f"{flag} {value}: must be {'>= ' + str(low) if value < low else '<= ' + str(high)}")


def outputs(*, files: dict[str, Path | None] | None = None, folders: dict[str, Path | None] | None = None) -> None:
    """Each given output file (``{"--json": path}``) and folder can be written; and no two are one."""
    seen: dict[Path, str] = {}
    for flag, path in (files or {}).items():
        if path is not None:
            check_output(path, flag)
            seen.setdefault(Path(path).resolve(), flag)
    for flag, path in (folders or {}).items():
        if path is not None:
            check_output(path, flag, folder=True)
            other = seen.get(Path(path).resolve())
            if other is not None:
                raise ConfigError(f"{flag} {path} and {other} name the same path; give two")


def empty_folder(path: Path, flag: str, *, allow: bool, allow_flag: str) -> None:
    """Refuse to write into a folder that already holds files, unless ``allow`` (``allow_flag``)."""
    if allow or not path.is_dir():
        return
    first = next(iter(sorted(path.iterdir())), None)
    if first is not None:
        raise ConfigError(f"{flag} {path}: the folder is not empty (it holds {first.name}); "
                          f"give a new or empty folder, or pass {allow_flag} to add to it")


__all__ = ["LIMITS", "empty_folder", "ints", "outputs"]
