# Every detected box shifted 8 px to the right (about 8 mm on the bench at the viewing height).
base: ../gear_assembly.yaml
faults:
  detection_bias: {shift_px: [8, 0], detections: 0}
