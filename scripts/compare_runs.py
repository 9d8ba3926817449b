"""Compare two ``taskctl run --out`` folders, wall-time fields left out.

    python scripts/compare_runs.py /tmp/speed/a /tmp/speed/b

Compares ``summary.json`` (every key but ``wall_time_s`` and ``provenance``, which names
the checkout) and ``ticks.jsonl`` line by line (every field but ``wall_time``). Prints the
first differences and exits 1 if there are any, 0 if the runs are the same.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

WALL_SUMMARY = {"wall_time_s", "provenance"}
WALL_LOG = {"wall_time", "provenance"}  # provenance names the checkout (commit, dirty)


def _strip(d: Any, drop: set[str]) -> Any:
    if isinstance(d, dict):
        return {k: _strip(v, drop) for k, v in d.items() if k not in drop}
    if isinstance(d, list):
        return [_strip(v, drop) for v in d]
    return d


def compare(a: Path, b: Path, show: int = 5) -> list[str]:
    diffs: list[str] = []
    sa = _strip(json.loads((a / "summary.json").read_text()), WALL_SUMMARY)
    sb = _strip(json.loads((b / "summary.json").read_text()), WALL_SUMMARY)
    for k in sorted(set(sa) | set(sb)):
        if sa.get(k) != sb.get(k):
            diffs.append(f"summary.json {k}: {sa.get(k)!r} != {sb.get(k)!r}")
    la = (a / "ticks.jsonl").read_text().splitlines()
    lb = (b / "ticks.jsonl").read_text().splitlines()
    if len(la) != len(lb):
        diffs.append(f"ticks.jsonl: {len(la)} lines != {len(lb)} lines")
    for i, (x, y) in enumerate(zip(la, lb, strict=False), start=1):
        rx, ry = _strip(json.loads(x), WALL_LOG), _strip(json.loads(y), WALL_LOG)
        if i == 1:  # the start line's config names the output folder
            rx.pop("config", None), ry.pop("config", None)
        if rx != ry:
            diffs.append(f"ticks.jsonl line {i}: {json.dumps(rx)[:300]} != {json.dumps(ry)[:300]}")
            if len(diffs) >= show:
                break
    return diffs


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    diffs = compare(Path(argv[0]), Path(argv[1]))
    for d in diffs:
        print(d)
    print("identical (wall-time fields left out)" if not diffs else f"{len(diffs)}+ difference(s)")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
