"""What the analysis takes and names that the study and the command line check without loading its numerics
(scipy and the compiled kernels cost a command about 0.8 s to import): the subject's mass range and the release
models' names."""

from __future__ import annotations

import numpy as np

from core.errors import InputError

MASS_RANGE_KG = (20.0, 250.0)
RELEASE_MODELS = ("free", "reaction", "reaction_freed")  # core.analysis.release fits them


def check_mass(mass_kg: float) -> float:
    lo, hi = MASS_RANGE_KG
    if not (np.isfinite(mass_kg) and lo <= mass_kg <= hi):
        raise InputError(f"mass {mass_kg} kg is outside {lo:g}-{hi:g} kg; enter the subject's mass in kg")
    return float(mass_kg)
