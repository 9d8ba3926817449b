"""Compare two ``taskctl eval align --json`` (or ``bench insertion --json``) results record by record,
wall-time fields left out.

    python scripts/compare_records.py BEFORE.json AFTER.json

Exits 1 and prints the first differences if any record differs, else 0.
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
    found = diffs(a, b)
    for d in found[:10]:
        print(d)
    n = len(a.get("trials", [])) if isinstance(a, dict) else 0
    print(f"identical ({n} trials; wall-time fields left out)" if not found else f"{len(found)} difference(s)")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
