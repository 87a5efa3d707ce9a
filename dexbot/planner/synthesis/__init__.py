"""Per-frame hand-motion synthesis: the nonlinear program of Liu 2009, §5 (Eq. 5–8).

For the current frame t the unknowns are, per hand, the joint angles q [rad] and torques u
[N·m], and per hand–object contact i the point h_i on its link (link frame, [m]) and the point
p_i on the object (object frame, [m]); everything else (the previous two frames' q, the object
pose, the base pose, ū, each contact's planned force, previous points and state) is a
parameter. The constraints are Eq. 5 (hand dynamics, backward differences), Eq. 6 (contact
coincidence, with the receding slack of an added contact), the surface patches, tangency,
Eq. 7 (no tangential slip, or slip along the friction force only; elastic rows for a finger
holding two contacts), the "line" row of a two-contact pinch, and the joint, speed and torque
limits; the objective is Eq. 8 (plus the task's optional motion weight and a tiny proximal
term). docs/planner.md gives the equations.

Modules: `frame_data` (structure, per-frame inputs, result), `options`, `symbols` (parameter
vector, per-contact shared expressions), `rows` (one function per constraint family and the
objective), `nlp` (the rows stacked into one NLP per contact structure), `frame_numbers`
(parameters and bounds of a frame), `solver` (sqpmethod/Ipopt settings), `compiled` (the
solver as C, cached on disk), `synthesizer` (`HandSynthesizer`, `SynthesizerCache`).
"""

from dexbot.planner.friction import tangent_frame_cs as contact_frame_cs
from dexbot.planner.synthesis.frame_data import (
    BaseInput,
    ContactInput,
    ContactSlot,
    FrameInput,
    FrameResult,
    SlipMode,
)
from dexbot.planner.synthesis.nlp import shared_finger_contacts
from dexbot.planner.synthesis.options import NLPSolver, SynthesisOptions
from dexbot.planner.synthesis.synthesizer import HandSynthesizer, SynthesizerCache

__all__ = [
    "BaseInput", "ContactInput", "ContactSlot", "FrameInput", "FrameResult", "HandSynthesizer",
    "NLPSolver", "SlipMode", "SynthesisOptions", "SynthesizerCache", "contact_frame_cs",
    "shared_finger_contacts",
]
