task: tasks/teach_peg.yaml
seed: 0
max_sim_time: 120.0
motion:
  speed_scale: 0.6
  tcp_offset_mm: 115.9
backend:
  type: mujoco
  control_period_ms: 4
