# The gear slips 1 mm in the hand (hand x) during the approach.
base: ../gear_assembly.yaml
faults:
  grasp: {slip_mm: [1.0, 0, 0], slip_at: ApproachUntilForce, slip_delay: 0.3, slip_duration: 0.2}
