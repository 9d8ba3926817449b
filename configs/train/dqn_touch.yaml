# Offline DQN training on the touch records (`taskctl train dqn --config configs/train/dqn_touch.yaml`):
# image + wrench, a continuous state, success within the 0.15 mm play (the fine +-0.2/1/5 mm table).
# Eight cells, as the PPO's (`make touch-grids view-grids`); the ninth (seed 3) held out.
# The DQN settings and why: shared/notes/rl.md (buffer 50k, learning_starts 1000, target update
# 1000, lr 1e-4) and docs/results/dqn_touch/: gamma 0.9 (a step nearer the hole is worth a tenth
# more), 3-step returns, half the episodes within 2 mm, the image pooled 2 x 2, and the exact
# evaluations scored as Align moves the policy (its step schedule, 0.7 / 0.3).
# A greedy DQN's success swings between evaluations: the best exact evaluation is the one exported.
algo: dqn
grid: data/touch_grid_s0.npz      # touch records: `make touch-grids` (taskctl sample --config configs/sample_touch.yaml --seed N)
more_grids: [data/touch_grid_s1.npz, data/touch_grid_s2.npz, data/touch_grid_v8.npz, data/touch_grid_v9.npz,
             data/touch_grid_v10.npz, data/touch_grid_v12.npz, data/touch_grid_v18.npz]
eval_grid: data/touch_grid_s3.npz  # a fourth cell, never trained on: the exact evaluations' (held-out cell, held-out starts)
out: taskctl/models/policies/dqn_touch
total_timesteps: 200000         # upper bound (the epsilon schedule spans it)
seed: 1                         # the shipped models/policies/dqn_touch's (its weights depend on it)
eval_every: 10000
target_success: 0.99
stop_after: 3
stop_export: last
features_dim: 256
net_arch: [128]
device: cpu
torch_threads: 2                # two threads: the shipped run's (the weights depend on it)
image_pool: 2
env:
  max_steps: 30
  beta: 10.0
  max_step_mm: 5.0
  noise_std: 2.0               # pixel noise (0-255) against the live images
  jitter_px: 1                 # px (1.6 mm at 64 px): beyond a cell's calibration residual (~0.6 mm); the wrench says exactly where
  wrench_noise: 0.05            # N of noise on each force axis, and its moment at torque_lever on each torque axis
  torque_lever_mm: 10
  play_mm: 0.15                # success: within the bore's radial play of the hole
  eval_starts: 500             # held-out starts (off the nodes) of each exact evaluation
  eval_step_decay: 0.7          # score the policy through Align's step schedule (the task file's)
  eval_step_min_gain: 0.3
  near_starts: 0.5             # of the training episodes start within near_radius of the hole
  near_radius_mm: 2.0
dqn:
  buffer_size: 50000            # about 1.6 GB of RAM at 64 x 64 x 3
  learning_starts: 1000
  exploration_fraction: 0.25
  exploration_final_eps: 0.05
  target_update_interval: 1000
  learning_rate: 1.0e-4
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  gamma: 0.9
  n_steps: 3
