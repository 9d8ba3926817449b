# The platform stands 6 deg from the yaw Detect assumes (peg about 2.6 mm from its estimate).
base: ../gear_assembly.yaml
faults:
  platform: {yaw_error_deg: 6}
