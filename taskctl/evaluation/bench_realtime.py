"""Real-time factor of the simulated cell, and where its wall time goes.

Runs each task as ``taskctl run --out`` does (:func:`~taskctl.run.assembly.run_assembly` with a
tick log, the safety monitor and the backend's force reflex), in one process, one after the
other, so that the ratios between them compare like with like on a shared machine:

- grasp + return (``configs/bench_grasp_return.yaml``: the first two stages of the whole
  task) and the whole assembly (``configs/gear_assembly.yaml``, ``make run``'s config);
- each with the wrist camera on demand (the default: a frame is rendered when a behaviour
  reads one) and streaming 320 x 240 at 10 Hz (``camera.mode: stream``: the continuous
  camera of this bench's earlier figure, and of the GUI).

The wall time of every run is split into its parts (:mod:`taskctl.core.timing`, timed at the
seams that own them, each part charged for itself only), reported as wall seconds per
simulated second (their sum is 1 / the real-time factor):

========================  ================================================================
``physics``               the backend's control periods: motors, pybullet's steps, the grasp
``force_reflex``          the backend's per-physics-step contact query (``ForceReflex``)
``rendering``             TinyRenderer frames and the camera's noise, wherever rendered
``controller``            the tree's ticks: the leaves' own work (IK, servo, planning)
``inference``             the detector's and the policy's ``predict``
``safety``                the safety monitor's check after every control period
``faults``                the fault injector and the recovery counter (after every period)
``logging``               the tick log: status and blackboard changes, events, JSON lines
``channel_sampler``       the log's 50 Hz channels (wrench, tool pose, gripper, peg offset)
``setup``                 configure and activate the cell, set the tree up (models load)
``other``                 the rest: the runner's own loop
========================  ================================================================
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hw.capabilities import SimTiming, missing_capability
from hw.interface import RobotSystem
from hw.readings import RGBDFrame
from taskctl.core.timing import WallSplit
from taskctl.run.assembly import load_run_config, run_assembly

DEFAULT_ASSEMBLY = Path("configs/gear_assembly.yaml")
DEFAULT_GRASP_RETURN = Path("configs/bench_grasp_return.yaml")
#: The continuous camera of the bench's earlier figure (at the configured 320 x 240).
STREAM: dict[str, Any] = {"mode": "stream", "rate_hz": 10.0}
PARTS = ("physics", "force_reflex", "rendering", "controller", "inference", "safety", "faults", "logging",
         "channel_sampler", "setup", "other")
RUNS = ("grasp_return", "assembly")
#: The parts that are not this project's Python (the simulator's C++ and its renderer).
NOT_PYTHON = ("physics", "rendering")


def _load() -> float | None:
    """The 1-minute load average (None where the OS has none)."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


class _SystemSeams:
    """Times the system's ``step`` and the camera's ``capture`` (pass-through wrappers), and
    the renderer's share of the captures, for the split of the backend's counters."""

    def __init__(self, split: WallSplit) -> None:
        self.split = split
        self.system: RobotSystem | None = None
        self.start: dict[str, float] = {}
        self.render_in_capture = 0.0

    def __call__(self, system: RobotSystem) -> None:
        if not isinstance(system, SimTiming):
            raise missing_capability(system, SimTiming, "bench motion")
        self.system, self.start = system, system.wall_times()
        split, timing = self.split, system
        system.step = split.timed(system.step, "step")  # type: ignore[method-assign]
        inner = system.camera.capture

        def capture(size: Sequence[int] | None = None) -> RGBDFrame | None:
            r0 = timing.wall_times()["render_s"]
            try:
                return split.timed(inner, "camera")(size=size)
            finally:
                self.render_in_capture += timing.wall_times()["render_s"] - r0

        system.camera.capture = capture  # type: ignore[method-assign]

    def backend(self) -> dict[str, float]:
        """The backend's counters over the run."""
        assert isinstance(self.system, SimTiming)
        end = self.system.wall_times()
        return {k: end[k] - self.start.get(k, 0.0) for k in end}


def bench_run(config: Path, camera: Mapping[str, Any] | None = None, name: str = "") -> dict[str, Any]:
    """One run of ``config`` (camera settings overridden by ``camera``), timed by part."""
    overrides = [f"backend.camera.{k}={v}" for k, v in (camera or {}).items()]
    loaded = load_run_config(config, overrides)
    split = WallSplit()
    seams = _SystemSeams(split)
    load0 = _load()
    with tempfile.TemporaryDirectory(prefix="taskctl-bench-") as tmp:
        cpu0 = time.process_time()
        summary = run_assembly(loaded, log_path=Path(tmp) / "ticks.jsonl", system_hook=seams, timing=split)
        cpu = time.process_time() - cpu0
    load1 = _load()
    wall, sim = float(summary["wall_time_s"]), float(summary["sim_time_s"])
    own, w = split.seconds, seams.backend()
    render_in_step = w["render_s"] - seams.render_in_capture
    parts = {
        "physics": own.get("step", 0.0) - w["reflex_s"] - render_in_step,
        "force_reflex": w["reflex_s"],
        "rendering": w["render_s"] + own.get("camera", 0.0) - seams.render_in_capture,
        "controller": own.get("tree", 0.0),
        "inference": own.get("inference", 0.0),
        "safety": own.get("safety", 0.0),
        "faults": own.get("faults", 0.0),
        "logging": own.get("log", 0.0),
        "channel_sampler": own.get("sampler", 0.0),
        "setup": own.get("setup", 0.0),
    }
    parts["other"] = wall - sum(parts.values())
    python = sum(v for k, v in parts.items() if k not in NOT_PYTHON)
    cam = loaded.cfg.backend.get("camera", {})
    size = f"{cam.get('width', 320)}x{cam.get('height', 240)}"
    mode = cam.get("mode", "on_demand")
    ticks = max(1, split.calls.get("tree", 0))
    return {
        "name": name or config.stem,
        "config": str(config),
        "backend": summary["provenance"]["world"]["backend"],
        "camera": f"stream {size} at {cam.get('rate_hz', 10.0):g} Hz" if mode == "stream"
        else f"on demand, {cam.get('resolution', 'native')} resolution ({size} configured)",
        "status": summary["status"],
        "sim_time_s": round(sim, 3),
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(sim / wall, 3),
        # the 1-minute load average of the machine when the run started and ended (2 cores: above
        # about 0.5 other jobs share them, and every wall figure of the run is inflated)
        "load_avg_1min": [_round(load0, 2), _round(load1, 2)],
        # physics alone (pybullet's steps, this run's own): the factor if all else were free, and
        # the share of it this run reached (realtime_factor / physics_floor_factor); both parts of
        # the same run share its load, so the ratio moves far less than either factor
        "physics_floor_factor": round(sim / max(parts["physics"], 1e-9), 3),
        "of_physics_floor": round(parts["physics"] / wall, 3),
        # what this project's Python costs per simulated second: every part but physics and
        # rendering (setup included), and without setup (a longer run's figure)
        "python_s_per_sim_s": round(python / sim, 4),
        "python_s_per_sim_s_running": round((python - parts["setup"]) / sim, 4),
        # without configuring the cell and loading the models: the factor of a longer run
        "realtime_factor_running": round(sim / (wall - parts["setup"]), 3),
        # the process's CPU time (all threads, the run's preparation too): on a machine shared with
        # other jobs it leaves out the time spent waiting for a core (not a core slowed by its neighbours)
        "cpu_time_s": round(cpu, 3),
        "realtime_factor_cpu": round(sim / cpu, 3),
        "frames": int(w["frames"]),
        "physics_steps": int(w["steps"]),
        "ticks": ticks,
        "physics_ms_per_step": round(parts["physics"] / max(1, w["steps"]) * 1e3, 4),
        "render_ms_per_frame": round(w["render_s"] / max(1, w["frames"]) * 1e3, 3),
        "controller_ms_per_tick": round(parts["controller"] / ticks * 1e3, 4),
        "wall_s": {k: round(v, 4) for k, v in parts.items()},
        "wall_s_per_sim_s": {k: round(v / sim, 4) for k, v in parts.items()},
        "outcome": {"result": summary["result"], "stages": [(s["name"], s["status"]) for s in summary["stages"]],
                    "align": summary["align"]},
    }


def bench_realtime(assembly: Path = DEFAULT_ASSEMBLY, grasp_return: Path = DEFAULT_GRASP_RETURN,
                   runs: Iterable[str] = RUNS, stream: bool = True) -> dict[str, Any]:
    """Each of ``runs`` with the streaming camera (``stream``: a backend whose camera streams),
    then on demand; their ratios."""
    configs = {"grasp_return": grasp_return, "assembly": assembly}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    out: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load_avg_1min_at_start": load}, "runs": [],
                           "on_demand_speedup": {}}
    t0 = time.perf_counter()
    for run in runs:
        streamed = bench_run(configs[run], STREAM, f"{run}, stream camera") if stream else None
        demand = bench_run(configs[run], None, f"{run}, on demand")
        out["runs"] += [demand] if streamed is None else [streamed, demand]
        if streamed is not None:
            out["on_demand_speedup"][run] = round(demand["realtime_factor"] / streamed["realtime_factor"], 3)
    out["bench_wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def markdown(res: Mapping[str, Any], profile: Mapping[str, Any] | None = None) -> str:
    """The runs as a short markdown table: the real-time factors with the load beside each, the
    physics floor and the Python per simulated second, and wall seconds per simulated second by
    part; then, with ``profile`` (:func:`tick_profile`), the seams of one control tick."""
    m = res["machine"]
    load = m.get("load_avg_1min_at_start")
    shared = load is not None and m.get("cpus") and load > 0.5
    note = (f"{m.get('cpus')} CPUs, 1-minute load average {load:.2f} when the bench started"
            + (" (shared with other jobs: the times are inflated; x real time (CPU) divides by the "
               "process's own CPU time, which leaves out waiting for a core but not a core slowed by its "
               "neighbours)" if shared else "") if load is not None else f"{m.get('cpus')} CPUs")
    head = ["run", "camera", "load (start, end)", "sim s", "wall s", "x real time", "x real time (CPU)",
            "physics floor x", "of floor", "Python s / sim s", *PARTS]
    lines = [f"`taskctl bench motion`: {note}.", "", "Wall seconds per simulated second, by part:", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in res["runs"]:
        split = [f"{r['wall_s_per_sim_s'][k]:.3f}" for k in PARTS]
        loads = ", ".join("-" if x is None else f"{x:.2f}" for x in r.get("load_avg_1min", [None, None]))
        lines.append(f"| {r['name']} | {r['camera']} | {loads} | {r['sim_time_s']:.2f} | {r['wall_time_s']:.2f} "
                     f"| {r['realtime_factor']:.2f} | {r['realtime_factor_cpu']:.2f} | {r['physics_floor_factor']:.2f} "
                     f"| {r['of_physics_floor']:.2f} | {r['python_s_per_sim_s']:.3f} | " + " | ".join(split) + " |")
    if profile:
        loads = ", ".join("-" if x is None else f"{x:.2f}" for x in profile["load_avg_1min"])
        lines += ["", f"One control tick of `{profile['config']}` under cProfile ({profile['ticks']} ticks, load "
                      f"{loads}; CPU times, with the profiler's cost; calls are exact):", "",
                  "| seam | calls per tick | us per tick | us per call |", "|---|---|---|---|"]
        lines += [f"| {r['seam'].strip()}{' (in the above)' if r['seam'].startswith(' ') else ''} "
                  f"| {r['calls_per_tick']:.3f} | {r['us_per_tick']:.1f} | {r['us_per_call']:.2f} |"
                  for r in profile["seams"]]
    return "\n".join(lines) + "\n"


#: The seams of one control tick in :func:`tick_profile`: (label, file suffix, function name);
#: a built-in's name is matched as a substring of cProfile's ``<built-in method ...>``.
TICK_SEAMS: tuple[tuple[str, str, str], ...] = (
    ("tree tick (all leaves)", "py_trees/behaviour.py", "tick_once"),
    ("  IK solve", "taskctl/motion/kinematics.py", "ik"),
    ("  FK", "taskctl/motion/kinematics.py", "fk"),
    ("  Cartesian servo update", "taskctl/motion/servo.py", "update"),
    ("  trajectory planning", "taskctl/motion/trajectory.py", "plan"),
    ("safety check", "taskctl/run/safety.py", "check"),
    ("  contact force (F/T read)", "taskctl/run/safety.py", "contact_force"),
    ("  joint and workspace checks", "taskctl/run/safety.py", "_arm_violation"),
    ("tick log (emit)", "taskctl/run/loop.py", "emit"),
    ("  status changes", "taskctl/ticklog/writer.py", "status_changes"),
    ("  blackboard changes", "taskctl/ticklog/writer.py", "blackboard_changes"),
    ("  JSON line writes", "taskctl/ticklog/writer.py", "write"),
    ("  channel sampler", "taskctl/ticklog/channels.py", "sample"),
    ("system step (control period)", "hw/pybullet/system.py", "_step"),
    ("  physics step", "~", "pybullet.stepSimulation"),
    ("  force reflex contact query", "hw/pybullet/system.py", "_watch_force"),
    ("  motor commands", "hw/pybullet/system.py", "_apply_motors"),
    ("wrist F/T read (any reader)", "hw/pybullet/sensors.py", "_read_raw"),
    ("joint state read (any reader)", "hw/pybullet/system.py", "_joint_state"),
    ("fault injector", "taskctl/run/injection.py", "observe"),
    ("pybullet joint state queries", "~", "pybullet.getJointStates"),
    ("pybullet single joint queries", "~", "pybullet.getJointState>"),
    ("pybullet link state queries", "~", "pybullet.getLinkState"),
    ("pybullet contact queries", "~", "pybullet.getContactPoints"),
)


def tick_profile(config: Path = DEFAULT_ASSEMBLY) -> dict[str, Any]:
    """One run of ``config`` (camera on demand) under cProfile: per control tick, the calls and the
    profiled CPU microseconds (own and callees) of each seam in :data:`TICK_SEAMS`.

    The call counts are deterministic (the run repeats), so they compare across machines and
    loads; the times are inflated by the profiler's own cost per call and by the machine's load
    (recorded beside them): compare them with each other, not with the unprofiled parts."""
    import cProfile
    import pstats

    loaded = load_run_config(config)
    # timed in the thread's CPU time: on a shared machine, wall time would charge every seam for
    # the waits for a core (each call then costs a clock read more: the times stay relative)
    prof = cProfile.Profile(time.thread_time)
    load0 = _load()
    with tempfile.TemporaryDirectory(prefix="taskctl-bench-") as tmp:
        prof.enable()
        try:
            summary = run_assembly(loaded, log_path=Path(tmp) / "ticks.jsonl")
        finally:
            prof.disable()
    stats: dict[tuple[str, int, str], tuple[int, int, float, float, Any]] = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    sim = float(summary["sim_time_s"])
    seams = []
    for label, suffix, name in TICK_SEAMS:
        calls, cum = 0, 0.0
        for (file, _, func), (_, nc, _, ct, _) in stats.items():
            builtin = file == "~"
            hit = (builtin and name in func) if suffix == "~" else (
                not builtin and file.replace("\\", "/").endswith(suffix) and func == name)
            if hit:
                calls, cum = calls + nc, cum + ct
        seams.append((label, calls, cum))
    ticks = max(1, seams[0][1])  # the root's tick_once: one per tree tick
    rows = [{"seam": label, "calls_per_tick": round(calls / ticks, 3), "us_per_tick": round(cum / ticks * 1e6, 1),
             "us_per_call": round(cum / max(calls, 1) * 1e6, 2)} for label, calls, cum in seams]
    return {"config": str(config), "status": summary["status"], "sim_time_s": round(sim, 3),
            "ticks": ticks,
            "load_avg_1min": [_round(load0, 2), _round(_load(), 2)], "seams": rows}
