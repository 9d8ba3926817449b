# Platform detector training (taskctl train detector). Schema:
# taskctl.training.train_detector.DetectorTrainConfig. Paths are relative to the repository root.
dataset: data/synth            # written by `taskctl synth` (taskctl.training.dataset format)
out: taskctl/models/detector   # weights.safetensors + manifest.json
input_size: [160, 128]         # network input (width, height), px; plain resize
widths: [8, 16, 32, 64]        # channels of the stride-2 stages (stride 16)
extra: [0, 1, 1, 1]            # extra stride-1 convs per stage
anchor: [0.3, 0.3]             # prior box size, fraction of the image
epochs: 12
batch_size: 32
lr: 3.0e-3
weight_decay: 5.0e-4
warmup_frac: 0.03
box_l1_weight: 5.0
augment:
  flip: true
  hsv_h: 0.02                  # hue shift, fraction of a turn
  hsv_s: 0.5
  hsv_v: 0.3
  translate: 0.1               # fraction of the image
  scale: 0.15
  noise: 0.03                  # max noise std, [0, 1] units
threshold: 0.5                 # confidence threshold for the held-out metrics
seed: 0
threads: 1                     # torch threads: one per training process
