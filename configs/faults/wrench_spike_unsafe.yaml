# A 45 N spike, above the 30 N safety limit: the safety monitor halts the run, robot at rest (not recoverable by design).
base: ../gear_assembly.yaml
faults:
  wrench: {mode: spike, spike: 45.0, at: ApproachUntilForce, delay: 1.0, duration: 0.012}
