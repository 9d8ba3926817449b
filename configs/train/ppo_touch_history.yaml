# The feeling PPO with a step history (issue 29, item 3: the step schedule learned, not imposed):
# `taskctl train ppo --config configs/train/ppo_touch_history.yaml`. The shipped ppo_touch's
# records, settings and seed, and three changes: the policy reads its own last step beside the
# wrench (env.history), a walk pays for its length (env.travel, per mm moved) and the action's
# curve is quadratic (small steps near the peg take a larger share of the action space).
# docs/results/ppo_history/ compares it with the same run without the history.
algo: ppo
grid: data/touch_grid_s0.npz      # touch records: `make touch-grids` (taskctl sample --config configs/sample_touch.yaml --seed N)
more_grids: [data/touch_grid_s1.npz, data/touch_grid_s2.npz, data/touch_grid_v8.npz, data/touch_grid_v9.npz,
             data/touch_grid_v10.npz, data/touch_grid_v12.npz, data/touch_grid_v18.npz]
eval_grid: data/touch_grid_s3.npz  # a fourth cell, never trained on: the exact evaluations' (held-out cell, held-out starts)
out: taskctl/models/policies/ppo_touch_history  # shipped after its held-out evaluation (docs/results/ppo_history/)
total_timesteps: 300000         # upper bound; stops early once solved
seed: 1                         # the shipped ppo_touch's
eval_every: 8192                # env steps between exact evaluations over all start cells
target_success: 0.99
stop_after: 3                   # consecutive solved evaluations before stopping
features_dim: 256
net_arch: [128]
image_pool: 1                   # the shipped run's; 2 averages 2 x 2 pixels first (faster; docs/results/train_speed/)
device: cpu
torch_threads: 1                # one thread: the shipped run's (the weights depend on it)
env:
  max_steps: 30
  beta: 10.0
  max_step_mm: 5.0              # PPO's [-1, 1] actions scaled to +-5 mm
  noise_std: 2.0               # pixel noise (0-255) against the live images
  jitter_px: 1                 # px (1.6 mm at 64 px): beyond a cell's calibration residual (~0.6 mm); the wrench says exactly where
  wrench_noise: 0.05            # N of noise on each force axis, and its moment at torque_lever on each torque axis
  torque_lever_mm: 10           # the lever of the torque noise: the shipped policy's
  play_mm: 0.15                # success: within the bore's radial play of the hole
  eval_starts: 500             # held-out starts (off the nodes) of each exact evaluation
  near_starts: 0.3             # of the training episodes start within near_radius of the hole
  near_radius_mm: 2.0
  travel: 0.02                 # reward per mm the gear moved (a walk pays for its length)
  action_curve: quadratic      # sign(a) a^2 x 5 mm: the fine steps near the peg
  history: true                # the policy reads its last step (over 5 mm) after the wrench
ppo:
  n_envs: 8
  n_steps: 128
  batch_size: 128
  n_epochs: 10
  learning_rate: 3.0e-4
  ent_coef: 0.0
  log_std_init: -1.0
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
