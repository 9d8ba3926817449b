"""What the paper reports, and the definitions its numbers rest on (stages, the 12 plotted starts)."""

from __future__ import annotations

from typing import Any

#: The paper's reported numbers (Experiments section).
PAPER: dict[str, Any] = {
    "success_rate": {"spiral": 0.19, "dqn": 0.90, "ppo": 1.00, "dqn_finetuned": 1.00},
    "time_s": {"ppo_finetuned": 6.0, "dqn_finetuned": 14.0},  # stage 2, "approximately" / "on average"
    "ats_12": {"ppo_finetuned": 1.3, "dqn_finetuned": 2.0, "spiral": 29.9},  # spiral: its 4 successes of 12
    "pipeline_s": 15.0,  # the two-stage assembly with the fine-tuned PPO
    "stage1_s": 9.0,
    "starts": 100,
    "budget_s": 50.0,
}

#: The stages (the shipped tree's top-level nodes) of stage 1 (find the peg, reach it) and of
#: stage 2 (align, insert, mesh). A record from before the wrappers had names of their own
#: (``Detect``, ``ApproachUntilForce``, ``Align``, ``RotateToMesh``) counts the same: one run
#: has one spelling or the other, never both.
STAGE1 = ("Return", "DetectPlatform", "ApproachOrRedetect", "Detect", "ApproachUntilForce")
STAGE2 = ("AlignOrSearch", "LowerTo", "MeshGear", "Align", "RotateToMesh")
GRASP = ("GraspGear", "Grasp")
#: The paper's traveling score and trajectory plot use the first 12 starts.
TRAJ_STARTS = 12
