"""The measured-path summary of a stage-2 trial (the honest traveling score)."""

from __future__ import annotations

import numpy as np

from taskctl.training.trials import measured_path_summary


def test_measured_path_counts_every_sample_and_thins_the_stored_path() -> None:
    # 3 mm straight in, then a 1 mm square detour at 0.01 mm resolution back to the target
    line = [(0.003 - 1e-5 * i, 0.0) for i in range(301)]
    detour = [(0.0, 1e-5 * i) for i in range(101)] + [(1e-5 * i, 0.001) for i in range(101)]
    detour += [(0.001, 0.001 - 1e-5 * i) for i in range(101)] + [(0.001 - 1e-5 * i, 0.0) for i in range(101)]
    s = measured_path_summary(line + detour, np.array([0.0, 0.0, 0.1]))
    assert abs(s["measured_length_mm"] - 7.0) < 1e-6  # 3 mm + 4 x 1 mm
    assert abs(s["measured_ats"] - 7.0 / 3.0) < 1e-4  # rounded to 4 places
    pts = np.asarray(s["measured_path_mm"])
    assert pts[0].tolist() == [3.0, 0.0] and np.allclose(pts[-1], [0.0, 0.0])
    assert len(pts) < 100  # thinned to 0.1 mm spacing; the length is of the full path
    assert measured_path_summary([(0.0, 0.0)], np.zeros(3))["measured_ats"] is None
