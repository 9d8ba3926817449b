# Return to the viewing pose, take the peg estimate as given (no detector: the kinematic
# backend's camera sees flat planes), approach until the F/T reads f_z on the peg top, retreat.
# The estimate is 3 mm off the peg axis, so the gear's face lands on the peg top.
description: kinematic backend smoke test
tree:
  sequence: KinematicSmoke
  children:
    - Return: {view_mm: [550, 100, 360]}
    - SetBlackboard: {key: /perception/peg_position, value: [0.528, 0.100, 0.036]}
      name: PegEstimate
    - timeout: {seconds: 8}
      name: ApproachTimeout
      child:
        ApproachUntilForce: {f_z: 4.0, f_max: 25.0, speed_mm: 4}
    - Retreat: {height_mm: 50}
