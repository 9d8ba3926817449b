# Grasp, return and approach until force through franky-sim (the CI run of the Franka backend):
# `taskctl run configs/franka_sim_short.yaml --seed S`. The peg estimate is given (no Detect), so
# the platform stays at its nominal place.
base: franka_sim.yaml
task: tasks/franka_grasp_approach.yaml
max_sim_time: 40.0
backend:
  scene:
    platform:
      xy_range_mm: [0, 0]
