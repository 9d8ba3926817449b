# `taskctl sample --config configs/sample_touch.yaml --out data/touch_grid.npz`: the touch record.
# The paper's 30 x 35 grid at 1 mm, but at every node the gear is set down on the peg top under
# the policy's 3 N push (lift 0.3 mm, move, press, rest 60 ms) and the image, the wrench and
# whether the bore dropped are recorded; then a 0.1 mm grid within 1 mm of the taught centre,
# where the 0.15 mm radial play lives (a 1 mm grid cannot say which 0.1 mm the bore is in).
# Before each set-down the sensor is zeroed in free air (the mean of 20 raw readings, 30 ms
# after the move) and the reading is the mean of the rest's last 20: the sensor's bias drifts
# over a grid's recording by more than the contact's own 0.2-0.3 N, so one tare at the
# teach-in is not enough.
rows: 30
cols: 35
pitch_mm: 1.0
target_rc: [15, 17]
image_size: [64, 64]
settle_ms: 30
speed_mm: 20
touch: true
touch_params:
  lift_mm: 0.3
  press_force: 3.0
  rest_time: 0.06
  tare: true          # zero the F/T sensor in free air before each set-down
  tare_settle: 0.03   # s at rest in free air first (the move's transient)
  average: 20         # readings averaged: the tare's, and the rest's last ones (the reading)
fine_pitch_mm: 0.1
fine_half_mm: 1.0
drop_depth_mm: 0.8
calibration:
  translation_mm: [0.0, 0.0]
  rotation_deg: 0.0
