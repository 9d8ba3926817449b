"""Perception: platform detection (TinyYolo), training, 3-D localisation, metrics.

Modules: :mod:`~taskctl.perception.dataset` (the YOLO-format dataset directory),
:mod:`~taskctl.perception.detector` (network, :class:`Detector` protocol, loader),
:mod:`~taskctl.perception.train` (training), :mod:`~taskctl.perception.localize`
(pixel + depth -> camera -> world, peg from platform), :mod:`~taskctl.perception.metrics`,
:mod:`~taskctl.perception.procedural` (procedural test images). Torch is imported only by
the detector and training modules.
"""
