"""Policy runtime: what a running tree needs to act with a learned alignment policy.

:mod:`~taskctl.policy.weights` (safetensors weights + manifest, inference policies),
:mod:`~taskctl.policy.networks` (the CNN), :mod:`~taskctl.policy.observation` (the wrist
image as the network sees it), :mod:`~taskctl.policy.actions` (the offset each action
commands) and :mod:`~taskctl.policy.spiral` (the spiral-search baseline). Training lives in
:mod:`taskctl.training`, above the behaviours.
"""
