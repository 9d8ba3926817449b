# Offline PPO training on the recorded grid (`taskctl train ppo`).
# The PPO settings and why: shared/notes/rl.md (8 envs, n_steps 128, batch 128, 10 epochs,
# lr 3e-4, ent_coef 0, log_std_init -1).
algo: ppo
grid: data/grid.npz             # written by `taskctl sample`
out: taskctl/models/policies/ppo
total_timesteps: 300000         # upper bound; stops early once solved
seed: 0
eval_every: 8192                # env steps between exact evaluations over all start cells
target_success: 0.99
stop_after: 3                   # consecutive solved evaluations before stopping
features_dim: 256
net_arch: []
device: cpu
torch_threads: 0                # 0 = torch default
env:
  max_steps: 30
  beta: 10.0
  max_step_mm: 5.0              # PPO's [-1, 1] actions scaled to +-5 mm
  noise_std: 2.0               # pixel noise (0-255) against the live images
  jitter_px: 0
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
