"""Stage 2: align the held gear's bore with the peg it can no longer see.

The gear rests on the peg top under a light, force-regulated push. Each step the wrist
image goes to the alignment method, whose x/y offset the servo executes; the gear drops
when the bore comes over the peg, and the drop ends the behaviour.

Methods:
- ``ppo`` / ``dqn``: a policy trained on the offline grid (1 mm cells). When it stalls (it
  arrives, or comes back to a point it visited: :mod:`~behaviors.align.stall`) the bore is
  within about a cell of the peg, finer than the grid can say; a small local spiral of
  ``micro_pitch`` (below the 0.3 mm diametral play), centred where the policy stopped or on
  the mean of the points it cycles over, then finds the hole; the policy resumes if that
  spiral ends without a drop, and the next local spiral is larger.
- a policy that feels (its manifest's ``obs_wrench``) reads the wrench beside the image, and
  each of its steps is a fresh touch (:class:`taskctl.motion.touch.Touch`: lift 0.3 mm, move,
  set down under the push, rest) as the grid was recorded, so the reading is the contact's,
  not the last slide's friction.
- ``spiral``: the paper's baseline, an Archimedean spiral about the contact point with a
  pitch matched to the clearance, at constant speed.

The gear "drops" when the measured tool height falls ``drop_depth`` below the contact
height; four sideways probes then check that the peg really is inside the bore (off the
peg's edge one direction is free) and centre the bore between the contacts. When the bore
catches the peg's edge (it sinks ``sink_depth`` below its resting height, the push loses its
contact, or in the local spiral the lateral force passes ``f_catch``) the search pauses and
the tool yields to the lateral force for up to ``comply_time``: the edge pushes the bore
towards the peg's axis, so yielding centres it, as a laterally compliant arm would; it yields
on while the gear keeps sinking, and if it does not drop, the search resumes where it paused.

When the probes meet nothing, a policy method's safety net (``local_search``; ``recoveries``
times a run) lifts the gear clear of the peg top and sets it down ``slide_back`` against the
step that slid it off, and the policy resumes; a hole found after that is credited to the
safety net, not the policy.

The package, by concern:
- :mod:`~behaviors.align.params`: the parameters, in groups (policy; contact and compliance;
  drop check and probes; safety net; recovery; spiral baseline);
- :mod:`~behaviors.align.state`: the phases, their transitions, and the small state object
  each phase keeps; :mod:`~behaviors.align.stall`: when a policy has stalled;
- :mod:`~behaviors.align.decoding`: the decodings between network and servo, read from the
  policy's manifest;
- :mod:`~behaviors.align.search`, :mod:`~behaviors.align.drop`, :mod:`~behaviors.align.recovery`:
  the phases' ticks; :mod:`~behaviors.align.behaviour`: the leaf, which joins them.

Decisions from outside: built with ``agent_obs_shape``, Align loads no policy; when a policy
step is due it takes the picture and waits: :attr:`Align.awaiting` holds the image, that
tick commands nothing (the caller holds the world still), and :meth:`Align.act` answers.
The next tick repeats the waiting one on fresh readings and a fresh picture and executes
the answer. The fine-tuning env (:mod:`taskctl.training.sim_env`) drives Align this way.
"""

from __future__ import annotations

from behaviors.align.behaviour import Align
from behaviors.align.decoding import Decoding, deployment_decoding, load_align_policy
from behaviors.align.params import AlignParams
from behaviors.align.recovery import RECOVER_HOLD
from behaviors.align.stall import Stall, StallRule
from behaviors.align.state import (
           SEARCH_PHASES,
           TRANSITIONS,
           Phase,
           PolicyWalk,
           Probing,
           Reading,
           Run,
           SpiralRun,
)

__all__ = ["RECOVER_HOLD", "SEARCH_PHASES", "TRANSITIONS", "Align", "AlignParams", "Decoding", "Phase",
           "PolicyWalk", "Probing", "Reading", "Run", "SpiralRun", "Stall", "StallRule", "deployment_decoding",
           "load_align_policy"]
