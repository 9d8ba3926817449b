# 40 % of the first two depth images lost in round holes (no return).
base: ../gear_assembly.yaml
faults:
  depth_holes: {at: Detect, frames: 2, fraction: 0.4, radius: 12}
