"""Offline pipelines: synthetic data and detector training, grid sampling, the offline and
sim environments, RL training and fine-tuning.

They sit above the runtime (they build cells and run trees) and below evaluation and the
command line; nothing in the runtime imports them.
"""
