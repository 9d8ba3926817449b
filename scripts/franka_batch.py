"""Whole runs through franky-sim, one per seed, with the Franka adapter's timing record.

    MUJOCO_GL=egl PYTHONPATH=$PWD python scripts/franka_batch.py configs/franka_sim.yaml 20 21 ... --out DIR

Writes DIR/seed_S.json per seed (the run's summary plus ``franka_timing``: the adapter's
tracking error, late periods, libfranka faults and the server's missed-command counts) and
prints one line per seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from taskctl.run.assembly import load_run_config, run_assembly


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("seeds", type=int, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        held: list[Any] = []
        summary = run_assembly(load_run_config(args.config, seed=seed), system_hook=held.append)
        summary["franka_timing"] = held[0].timing() if held and hasattr(held[0], "timing") else None
        (args.out / f"seed_{seed}.json").write_text(json.dumps(summary, indent=1, default=str))
        t = summary["franka_timing"] or {}
        print(f"seed {seed}: {summary['status']} seated={summary['result']['seated']} "
              f"meshed={summary['result']['meshed']} sim {summary['sim_time_s']} s wall {summary['wall_time_s']} s "
              f"tracking mean {t.get('tracking_mean_rad')} max {t.get('tracking_max_rad')} rad "
              f"faults {len(t.get('faults', []))} server {t.get('server')}", flush=True)


if __name__ == "__main__":
    main()
