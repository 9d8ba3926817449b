"""Perception runtime: platform detection (TinyYolo) and 3-D localisation.

:mod:`~taskctl.perception.detector` (network, :class:`Detector` protocol, loader),
:mod:`~taskctl.perception.localize` (pixel + depth -> camera -> world, peg from platform),
:mod:`~taskctl.perception.metrics` (IoU, AP). The dataset, synthetic renders and detector
training are offline pipelines in :mod:`taskctl.training`. Torch is imported only by the
detector module.
"""
