# The gear cell through the real driver stack: franky-control / libfranka against franky-sim's
# MuJoCo FR3 (served on 127.0.0.1 from this process, started and stopped by the backend; another
# loopback address with --set backend.host=127.0.0.2, to run several at once).
# The whole assembly (tasks/gear_assembly.yaml, as configs/gear_assembly_mujoco.yaml runs it):
# `taskctl run configs/franka_sim.yaml --seed S`; needs `pip install -e '.[franka]'`;
# MUJOCO_GL=egl for the wrist camera's offscreen renders. configs/franka_sim_short.yaml: grasp,
# return and approach until force alone (CI).
task: tasks/gear_assembly.yaml
seed: 0
max_sim_time: 90.0
motion:
  speed_scale: 0.6             # of the FR3's published joint limits
  tcp_offset_mm: 115.9         # flange to the held gear's bottom face
safety:
  force_limit: 30.0            # N: also libfranka's Cartesian collision threshold
backend:
  type: franka
  robot: fr3
  host: 127.0.0.1
  realtime: ignore             # no real-time kernel here (RealtimeConfig.Ignore)
  control_period_ms: 4
  ft: mujoco                   # the MuJoCo force/torque sensor at the flange (franky-sim's wrench estimate reads 0)
  camera: {source: mujoco}
  sim:
    enabled: true
    realtime_factor: 0.25       # the server paced at 1 ms per 4 ms: on 2 loaded cores it then keeps the pace
                               # (unpaced at 1.0 it reached 0.02-0.04 x real time, its loop and the controller
                               # fighting for the GIL; docs/results/franka/README.md)
  scene:                       # the shared cell (hw/cell), as configs/gear_assembly_mujoco.yaml builds it
    platform:
      centre_mm: [550, 100]
      xy_range_mm: [40, 40]    # the platform's random placement on the bench (seeded)
