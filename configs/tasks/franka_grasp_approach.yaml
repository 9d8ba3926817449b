# Grasp, return and approach-until-force: the stages the Franka backend runs through
# franky-sim today (its interim cell's gear is solid: it lands on the peg top, it cannot seat).
# The peg estimate is the cell's nominal peg top, 3 mm off its axis (no detector: the
# detector was trained on pybullet renders), as the kinematic smoke test does.
description: Franka (franky-sim) grasp, return, approach until force
tree:
  sequence: FrankaGraspApproach
  children:
    - timeout: {seconds: 20}
      name: Grasp
      child:
        # franky-sim's hand reads 17 mm on the 22 mm gear (its finger pads sit inside the joints' width)
        Grasp: {gear_mm: [400, -300, 60], yaw_deg: 0, force: 20, width_mm: 17}
    - Return: {view_mm: [550, 100, 360]}
    - SetBlackboard: {key: /perception/peg_position, value: [0.528, 0.100, 0.036]}
      name: PegEstimate
    - timeout: {seconds: 10}
      name: ApproachUntilForce
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - Retreat: {height_mm: 50}
