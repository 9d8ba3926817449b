# A fast smoke run on the kinematic backend (no physics engine, analytic contact model):
# `taskctl run configs/kinematic_smoke.yaml`. It proves the hw interfaces with a second,
# different adapter: the tree feels the peg top through the F/T sensor and retreats.
task: tasks/kinematic_smoke.yaml
seed: 0
max_sim_time: 20.0
motion:
  speed_scale: 0.6
  tcp_offset_mm: 115.9
backend:
  type: kinematic
  control_period_ms: 4
  tool_offset_mm: 115.9
