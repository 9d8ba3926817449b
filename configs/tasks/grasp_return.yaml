# Grasp + return: the first two stages of tasks/gear_assembly.yaml without its recovery
# branches (a fault-free run takes none of them). `taskctl bench motion` times it alone
# (configs/bench_grasp_return.yaml).
tree:
  sequence: GraspReturn
  children:
    - timeout: {seconds: 20}
      name: GraspGear
      child:
        Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20}
    - Return:
        view_mm: [550, 100, 360]
        xy_range_mm: [50, 50]       # the paper's "any position of the x/y plane": seeded per run
