# A 26.5 N spike (above the approach's f_max of 25 N, below the 30 N safety limit) for 12 ms: retract and retry.
base: ../gear_assembly.yaml
faults:
  wrench: {mode: spike, spike: 26.5, at: ApproachUntilForce, delay: 1.0, duration: 0.012}
