"""Learning: the offline grid dataset and environment, the CNN, DQN/PPO training, policy
weights I/O, inference policies and the spiral-search baseline."""
