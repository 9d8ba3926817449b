# NaN wrench readings for 20 ms, 1 s into the approach: the approach fails, retracts and retries.
base: ../gear_assembly.yaml
faults:
  wrench: {mode: nan, at: ApproachUntilForce, delay: 1.0, duration: 0.02}
