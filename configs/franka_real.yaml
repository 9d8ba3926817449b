# A real Franka cell through franky-control / libfranka (not run in CI; the same adapter as
# configs/franka_sim.yaml). Read docs/franka.md and do its checklist before the first motion.
# `taskctl run configs/franka_real.yaml` with the franka extra (`pip install -e '.[franka]'`).
task: tasks/franka_grasp_approach.yaml
seed: 0
max_sim_time: 60.0
motion:
  speed_scale: 0.3             # of the robot's published joint limits: half the simulated cell's for a first run
  tcp_offset_mm: 115.9         # flange to the held gear's bottom face: measure it on your gripper fingers
safety:
  force_limit: 20.0            # N: the run's force halt and libfranka's Cartesian collision threshold
  workspace_min_mm: [250, -400, 5]
  workspace_max_mm: [750, 400, 600]
backend:
  type: franka
  robot: fr3                   # or panda (an original Panda: libfranka < 0.10, a franky build against it)
  host: 172.16.0.2             # the robot's FCI address (the Control box's shop-floor network port)
  realtime: enforce            # a PREEMPT_RT kernel; "ignore" only for a first, slow test
  control_period_ms: 4
  collision_torque: [20, 20, 18, 18, 16, 14, 12]   # N m per joint
  collision_cartesian_torque: 25.0                  # N m
  ft: robot                    # the robot's external wrench estimate (O_F_ext_hat_K); a wrist sensor needs its driver
  camera:
    source: realsense          # pip install pyrealsense2
    width: 640
    height: 480
    mount_xyz_mm: [65, 0, 30]     # the optical centre in the hand frame: from your hand-eye calibration
  sim: {enabled: false}
