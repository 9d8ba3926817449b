# The whole assembly, as the paper runs it: grasp from the tray, back to the viewing pose,
# stage 1 (detect, approach until f_z) and stage 2 (align, lower to h_t, rotate to mesh).
# Parameters are SI; `_mm` / `_deg` / `_ms` suffixes are converted on load.
tree:
  sequence: GearAssembly
  children:
    - timeout: {seconds: 8}
      name: Grasp
      child:
        Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20}
    - Return:
        view_mm: [550, 100, 360]
        xy_range_mm: [50, 50]       # the paper's "any position of the x/y plane": seeded per run
    - retry: {attempts: 2}
      name: Detect
      child:
        Detect: {peg_offset_mm: [-25, 0], peg_height_mm: 16, min_confidence: 0.5}
    - timeout: {seconds: 8}
      name: ApproachUntilForce
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - timeout: {seconds: 50}        # the paper's budget for stage 2
      name: Align
      child:
        Align: {method: ppo, press_force: 3.0}
    - LowerTo: {h_t_mm: 3.6}
    - timeout: {seconds: 8}
      name: RotateToMesh
      child:
        RotateToMesh: {press_force: 2.0, sweep_deg: 10}
    - Release: {}
    - Retreat: {height_mm: 50}
