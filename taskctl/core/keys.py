"""Blackboard key names shared by the behaviours, the runner and the tick log.

One module of absolute key names (py_trees' ``/`` namespaces), so that a reader finds every
piece of shared state by its name and a typo is an ``AttributeError`` at import rather than
a key that is silently never read. Values are SI (m, s, rad) in the world frame ``W`` unless
a docstring says otherwise. Behaviour authors add their keys here.
"""

from __future__ import annotations

SIM_TIME = "/sim/time"
"""float, s: the system clock at the current tick (written by the runner before each tick)."""

SEED = "/run/seed"
"""int: the run's random seed, for behaviours that draw random numbers (spiral start, noise)."""

PLATFORM_POSITION = "/perception/platform_position"
"""(3,) float array, m, frame W: centre of the detected target platform."""

PEG_POSITION = "/perception/peg_position"
"""(3,) float array, m, frame W: the peg's axis point at its top face, from the detection; its
x/y refined by Align where a policy stopped (see ``AlignParams.refine_estimate``)."""

GEAR_IN_HAND = "/grasp/gear_in_hand"
"""bool: the gripper holds the 20-tooth gear (set by Grasp, cleared on release)."""

PEG_TOP_Z = "/approach/peg_top_z"
"""float, m, frame W: the peg top's height for stage 2: the approach's contact height when the
gear stopped on the peg top, else (it went straight over the peg) the detection's estimate."""

CONTACT_HEIGHT = "/approach/contact_height"
"""float, m, frame W: hand height at which the approach felt contact (``f_z`` above threshold)."""

ALIGN_PATH = "/align/path"
"""(N, 2) float array, m, frame W: x, y set-points the alignment visited, for the travelling score."""

TOOL_YAW = "/grasp/tool_yaw"
"""float, rad: yaw of the tool about world z, kept from the grasp through the assembly."""

ALIGN_TIME = "/align/time"
"""float, s: simulated time the alignment took."""

ALIGN_STEPS = "/align/steps"
"""int: policy (or spiral) steps the alignment took."""

ALIGN_ATTRIBUTION = "/align/attribution"
"""dict: who found the hole (``found_by``: ``policy``, ``local_search`` or ``spiral``; ``None``
when nothing did), ``found_while_yielding``, ``policy_steps`` (0 for the spiral method, whose
travel is ``spiral_mm``), ``local_searches``, ``yields``, ``recoveries`` (slides off the peg's
edge set back onto its top: a hole found after one is ``local_search``'s), ``revisits_avoided``
(a DQN's steps that took its next-best action, ``AlignParams.avoid_revisits``; the hole is still
the policy's: its own values chose)."""

GEAR_Z_BLOCK = "/lower/block_height"
"""float, m, frame W: tool height at which the lowered gear stopped on the mounted gear's teeth."""

MESHED = "/rotate/meshed"
"""bool: the rotary search dropped the gear into mesh."""
