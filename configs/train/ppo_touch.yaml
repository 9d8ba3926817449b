# Offline PPO training on the touch records (`taskctl train ppo --config configs/train/ppo_touch.yaml`):
# image + wrench, a continuous state, success within the 0.15 mm play. Eight cells: three that
# differ by their calibration residuals (`make touch-grids`, scene seeds 0-2) and five whose
# view differs more (`make view-grids`: the platform turned by 2.5 / -3.5 / 4 deg, scene seeds
# 8-10, or the camera mount off by 0.5 / 0.7 deg, seeds 12 and 18), each taught in by the cell's
# own means; a ninth (seed 3) held out for the exact evaluations.
# The PPO settings and why: shared/notes/rl.md (8 envs, n_steps 128, batch 128, 10 epochs,
# lr 3e-4, ent_coef 0, log_std_init -1).
algo: ppo
grid: data/touch_grid_s0.npz      # touch records: `make touch-grids` (taskctl sample --config configs/sample_touch.yaml --seed N)
more_grids: [data/touch_grid_s1.npz, data/touch_grid_s2.npz, data/touch_grid_v8.npz, data/touch_grid_v9.npz,
             data/touch_grid_v10.npz, data/touch_grid_v12.npz, data/touch_grid_v18.npz]
eval_grid: data/touch_grid_s3.npz  # a fourth cell, never trained on: the exact evaluations' (held-out cell, held-out starts)
out: taskctl/models/policies/ppo_touch
total_timesteps: 300000         # upper bound; stops early once solved
seed: 1                         # the shipped models/policies/ppo_touch's (its weights depend on it)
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
