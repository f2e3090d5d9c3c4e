"""What the analysis takes and names that the study and the command line use without loading its numerics
(scipy and the compiled kernels cost a command about 0.8 s to import): the subject's mass range, the largest
reaction a subject can add, the release models' names and the trials a pooled fit needs."""

from __future__ import annotations

import numpy as np

from core.analysis.pendulum import G_M_S2
from core.errors import InputError

MASS_RANGE_KG = (20.0, 250.0)
RELEASE_MODELS = ("free", "reaction", "reaction_freed")  # core.analysis.release fits them
MIN_TRIALS = 2  # a subject's pooled fit (core.analysis.pooled) needs this many trials
# m: a standing subject's own torque moves the centre of pressure under the foot, no further than the foot is
# long (a large adult's), so the reaction is at most m g times this. Unbounded, an over-damped record at the
# paper's noise was fitted as a body a hundred times too stiff held by a reaction of thousands of N m that fades
# as the body would have moved (k_s 35600 N m/rad and a = -2900 N m for a true 396 and none): a ridge on which
# k_s's interval closed far above the truth
REACTION_LEVER_M = 0.3


def max_reaction_nm(mass_kg: float) -> float:
    """The largest reaction torque (N m) a standing subject of mass_kg kg can add at the ankle."""
    return float(mass_kg) * G_M_S2 * REACTION_LEVER_M


def check_mass(mass_kg: float) -> float:
    lo, hi = MASS_RANGE_KG
    if not (np.isfinite(mass_kg) and lo <= mass_kg <= hi):
        raise InputError(f"mass {mass_kg} kg is outside {lo:g}-{hi:g} kg; enter the subject's mass in kg")
    return float(mass_kg)
