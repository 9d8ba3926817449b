# The kinematic smoke task on the example cell: `taskctl run examples/taskctl-example-cell/configs/example_cell.yaml`
task: ../../../configs/tasks/kinematic_smoke.yaml
seed: 0
max_sim_time: 20.0
motion:
  speed_scale: 0.6
  tcp_offset_mm: 115.9
backend:
  type: example_cell
  control_period_ms: 4
  tool_offset_mm: 115.9
