# Fine-tuning an offline policy in the physics sim with the sparse reward
# (`taskctl finetune ppo|dqn`; algo, parent policy and output folder come from the command:
# --policy defaults to taskctl/models/policies/<algo>, --out to .../<algo>_finetuned).
# The paper fine-tunes on the real robot for about 10 minutes: max_wall_s bounds training and
# its periodic evaluations (the wall times: docs/results/finetune/).
total_timesteps: 1024           # env steps (upper bound; PPO rounds up to whole rollouts)
max_wall_s: 600                 # s of wall time for training + periodic evaluations
seed: 0
eval_every: 512                 # env steps between evaluations on the fixed starts
eval_starts: 10                 # fixed starts of the periodic evaluation (draw_starts rule)
eval_seed: 1000
final_eval_starts: 20           # parent vs fine-tuned on the same starts at the end (0 = skip)
final_eval_seed: 2000
device: cpu
torch_threads: 1
align:                          # Align parameters of the sim env (a task file's keys)
  local_search: false           # policy only: the reward is for the policy's own drop, no local spiral's
env:
  max_steps: 30                 # actions per episode
  reach_mm: 15.0                # starts within this of the peg axis
  step_time_limit: 10.0         # s of simulated time for one action
backend: {}                     # the cell it is tuned in, as a task file's backend: (pybullet), e.g.
                                # --set backend.scene.platform.yaw_deg=3 (a platform turned by 3 deg)
ppo:                            # the value head is not in the export: it starts at zero
  n_steps: 128
  batch_size: 32
  n_epochs: 4
  learning_rate: 1.0e-5
  ent_coef: 0.0
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.1
  vf_coef: 0.5
  max_grad_norm: 0.5
dqn:                            # low exploration: the parent already solves most starts
  buffer_size: 5000
  learning_starts: 64
  exploration_fraction: 0.5
  exploration_initial_eps: 0.05
  exploration_final_eps: 0.02
  target_update_interval: 200
  learning_rate: 5.0e-5
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  gamma: 0.95
  n_steps: 1                    # n-step returns (a parent trained with 3 is tuned with --set dqn.n_steps=3)
