# Every detected box shifted 24 px to the right (about 25 mm on the bench at the viewing height).
# Detect's top-face refinement searches a window 15 % larger than the box, so shifts up to
# about 18 px are absorbed entirely; this one is not.
base: ../gear_assembly.yaml
faults:
  detection_bias: {shift_px: [24, 0], detections: 0}
