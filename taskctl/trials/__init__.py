"""The stage-2 trial harness: one cell grasped once, each trial from a saved state. Shared by
the evaluations (``eval align``, the paper's experiments) and the fine-tuning env."""
