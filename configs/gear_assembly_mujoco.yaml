# One whole assembly in MuJoCo (hw/mujoco), the same task tree as configs/gear_assembly.yaml:
# `taskctl run configs/gear_assembly_mujoco.yaml`.
task: tasks/gear_assembly.yaml
seed: 0
max_sim_time: 90.0             # s of simulated time (a run that falls back to the spiral: ~75 s)
motion:
  speed_scale: 0.6             # of the Panda's published joint limits
  tcp_offset_mm: 115.9         # flange to the held gear's bottom face
backend:
  type: mujoco
  control_period_ms: 4
  scene:
    platform:
      centre_mm: [550, 100]
      xy_range_mm: [40, 40]    # the platform's random placement on the bench (seeded)
      yaw_range_deg: 0
