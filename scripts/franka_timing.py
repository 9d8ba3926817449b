"""Timing of libfranka's 1 kHz loop against franky-sim's Python server on this machine.

    MUJOCO_GL=egl PYTHONPATH=$PWD python scripts/franka_timing.py [--seconds 4] [--realtime-factor 1.0]

Runs the Franka adapter (hw/franka) against franky-sim in this process and follows a joint
sinusoid (joints 1 and 7, 0.5 Hz) through the product's path (Arm.command + step at 4 ms), then
prints JSON: the server's ticks, the ticks of a running motion without a new command packet (a
real robot's communication-constraint count), the longest run of them, the tick wall times,
the robot-time / wall-time ratio (the real-time factor reached), and the joint tracking error
one control period after each target (rad, the largest joint).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hw.franka.devices import CameraConfig
from hw.franka.system import FrankaConfig, FrankaSystem, SimConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=4.0, help="s of robot time to follow the sinusoid")
    ap.add_argument("--realtime-factor", type=float, default=1.0)
    args = ap.parse_args()
    cfg = FrankaConfig(realtime="ignore", ft="mujoco", camera=CameraConfig(source="mujoco"),
                       sim=SimConfig(enabled=True, realtime_factor=args.realtime_factor))
    s = FrankaSystem(cfg)
    s.configure()
    s.activate()
    try:
        q0 = s.arm.read().position
        w = 2 * np.pi * 0.5
        n = int(args.seconds / s.control_period)
        t_robot0, wall0 = s._robot_time(), time.perf_counter()
        for k in range(n):
            t = (k + 1) * s.control_period
            q, v = q0.copy(), np.zeros(7)
            for j, a in ((0, 0.1), (6, 0.2)):
                q[j] += a * np.sin(w * t)
                v[j] = a * w * np.cos(w * t)
            s.arm.command(q, v)
            s.step()
        rtf = (s._robot_time() - t_robot0) / (time.perf_counter() - wall0)
        out = s.timing()
        out["real_time_factor_reached"] = round(rtf, 3)
        out["periods"] = n
        print(json.dumps(out, indent=1))
    finally:
        s.shutdown()


if __name__ == "__main__":
    main()
