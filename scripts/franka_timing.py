"""Timing of libfranka's 1 kHz loop against franky-sim's Python server on this machine.

    MUJOCO_GL=egl PYTHONPATH=$PWD python scripts/franka_timing.py [--seconds 4] \
        [--realtime-factors 1.0 0.25] [--host 127.0.0.1] [--out docs/results/franka/timing.json]

For each real-time factor (franky-sim's pace: a server tick of 1 ms simulated every 1 ms / factor
of wall time at most; franky-sim has no lockstep mode), runs the Franka adapter (hw/franka)
against franky-sim in this process and follows a joint sinusoid (joints 1 and 7, 0.5 Hz) through
the product's path (Arm.command + step at 4 ms). Records, as JSON: the server's ticks, the ticks
of a running motion without a new command packet (what a real robot counts against
``control_command_success_rate``), the longest run of them and the runs of 20 (where a real
Franka stops with ``communication_constraints_violation``), the tick wall times, the real-time
factor reached (robot time / wall time), the joint tracking error one control period after each
target (rad, the largest joint), libfranka faults, and the load average around the run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from hw.franka.devices import CameraConfig
from hw.franka.system import FrankaConfig, FrankaSystem, SimConfig
from taskctl.run.provenance import driver_versions


def follow(seconds: float, factor: float, host: str) -> dict[str, Any]:
    cfg = FrankaConfig(realtime="ignore", host=host, ft="mujoco", camera=CameraConfig(source="mujoco"),
                       sim=SimConfig(enabled=True, realtime_factor=factor))
    s = FrankaSystem(cfg)
    s.configure()
    s.activate()
    load0 = os.getloadavg()
    try:
        q0 = s.arm.read().position
        w = 2 * np.pi * 0.5
        n = int(seconds / s.control_period)
        t_robot0, wall0 = s._robot_time(), time.perf_counter()
        for k in range(n):
            t = (k + 1) * s.control_period
            q, v = q0.copy(), np.zeros(7)
            for j, a in ((0, 0.1), (6, 0.2)):
                q[j] += a * np.sin(w * t)
                v[j] = a * w * np.cos(w * t)
            s.arm.command(q, v)
            s.step()
        wall = time.perf_counter() - wall0
        out = s.timing()
        out["real_time_factor_reached"] = round((s._robot_time() - t_robot0) / wall, 3)
        out["wall_s"] = round(wall, 2)
    finally:
        s.shutdown()
    out["server"] = s.timing()["server"]  # after close: the whole loop's counts
    out |= {"realtime_factor": factor, "periods": n, "robot_seconds": seconds,
            "load_average_1min": [round(load0[0], 2), round(os.getloadavg()[0], 2)]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=4.0, help="s of robot time to follow the sinusoid")
    ap.add_argument("--realtime-factors", type=float, nargs="+", default=[1.0, 0.25])
    ap.add_argument("--host", default="127.0.0.1", help="the loopback address the simulated robot serves on")
    ap.add_argument("--out", type=Path, help="write the JSON here too")
    args = ap.parse_args()
    runs = [follow(args.seconds, f, args.host) for f in args.realtime_factors]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    doc = {"commit": commit, "cpus": os.cpu_count(), "driver": driver_versions({"type": "franka", "robot": "fr3",
                                                                                 "sim": {"enabled": True}}),
           "runs": runs}
    text = json.dumps(doc, indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
