"""Compare two ``taskctl eval align --json`` (or ``bench insertion --json``) results record by record,
wall-time fields left out.

    python scripts/compare_records.py BEFORE.json AFTER.json

Exits 1 and prints the first differences if any record differs, else 0. A result on fewer
starts is compared with the other's first trials.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

WALL = {"wall_time_s", "wall_s", "setup_s", "bench_wall_s"}


def _strip(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if k not in WALL}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def diffs(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in diffs(a.get(k), b.get(k), f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in diffs(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {str(a)[:120]} != {str(b)[:120]}"]


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    a, b = (_strip(json.loads(Path(p).read_text())) for p in argv)
    na, nb = (len(x.get("trials", [])) if isinstance(x, dict) else 0 for x in (a, b))
    if na != nb:  # a run on fewer starts: its trials against the other's first ones (the starts and
        # trial seeds are drawn in order, each trial from the same snapshot); the aggregates differ
        n = min(na, nb)
        found = diffs(a["trials"][:n], b["trials"][:n], "/trials")
        what = f"the first {n} trials of {max(na, nb)}; aggregates not compared"
    else:
        found, what = diffs(a, b), f"{na} trials"
    for d in found[:10]:
        print(d)
    print(f"identical ({what}; wall-time fields left out)" if not found else f"{len(found)} difference(s) ({what})")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
