# Offline DQN training on the recorded grid (`taskctl train dqn`).
# The DQN settings and why: shared/notes/rl.md (buffer 50k, learning_starts 1000,
# exploration_fraction 0.3, target update 1000, lr 1e-4). A greedy DQN's success swings
# between evaluations: the best exact evaluation is the one exported.
algo: dqn
grid: data/grid.npz             # written by `taskctl sample`
out: taskctl/models/policies/dqn
total_timesteps: 150000
seed: 0
eval_every: 10000
target_success: 0.99
stop_after: 3
features_dim: 256
net_arch: []
device: cpu
torch_threads: 0
env:
  max_steps: 30
  beta: 10.0
  max_step_mm: 5.0
  noise_std: 2.0               # pixel noise (0-255) against the live images
  jitter_px: 0
dqn:
  buffer_size: 50000            # about 1.6 GB of RAM at 64 x 64 x 3
  learning_starts: 1000
  exploration_fraction: 0.3
  exploration_final_eps: 0.05
  target_update_interval: 1000
  learning_rate: 1.0e-4
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  gamma: 0.99
