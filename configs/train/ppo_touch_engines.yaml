# The feeling PPO on both engines' touch records (issue 31: close the zero-shot gap):
# `taskctl train ppo --config configs/train/ppo_touch_engines.yaml --out DIR`. The shipped
# ppo_touch's settings on two cells of scene seed 0, one recorded in pybullet (`make
# touch-grids`) and one in MuJoCo by the same teach-in and sampler
# (`taskctl sample --config configs/sample_touch.yaml --set backend.type=mujoco --seed 0
# --out data/touch_grid_mj0.npz`); the checkpoints are chosen on the MuJoCo cell's held-out
# starts (off the grid's nodes, but a training cell: a screening, not a held-out figure).
algo: ppo
grid: data/touch_grid_s0.npz      # pybullet, scene seed 0
more_grids: [data/touch_grid_mj0.npz]  # MuJoCo, scene seed 0
eval_grid: data/touch_grid_mj0.npz
out: runs/ppo_touch_engines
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
