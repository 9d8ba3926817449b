# `taskctl sample --config configs/sample.yaml --out data/grid.npz`: the offline grid.
rows: 30
cols: 35
pitch_mm: 1.0
target_rc: [15, 17]
image_size: [64, 64]          # (height, width) of the policy input
hover_mm: 0.5                 # gear bottom above the peg top while recording
settle_ms: 30
speed_mm: 20                  # mm/s between points
calibration:                  # taught centre vs. the true peg: the paper's mismatch
  translation_mm: [0.0, 0.0]
  rotation_deg: 0.0
