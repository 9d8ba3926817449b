# Grasp, return and approach-until-force: the stages the Franka backend runs through
# franky-sim. The peg estimate is given (no Detect), so the platform stays at its nominal place.
# The estimate is the nominal peg top, 3 mm off its axis, so the gear lands on the peg top
# (as configs/tasks/kinematic_smoke.yaml does).
description: Franka (franky-sim) grasp, return, approach until force
tree:
  sequence: FrankaGraspApproach
  children:
    - timeout: {seconds: 20}
      name: GraspGear
      child:
        # franky-sim's hand reads 19 mm on the gear's 22 mm tips (its pads sit inside the joints' width)
        Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20, width_mm: 19}
    - Return: {view_mm: [550, 100, 360]}
    - SetBlackboard: {key: /perception/peg_position, value: [0.528, 0.100, 0.036]}
      name: PegEstimate
    - timeout: {seconds: 10}
      name: ApproachTimeout
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - Retreat: {height_mm: 50}
