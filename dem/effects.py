"""Optional physical effects beyond the paper's linear model, switched on as ``effects.<name>``.

Each entry: name -> (description, unit of its strength, allowed range).
"""
from __future__ import annotations

import math

from .errors import InputError

EFFECTS: dict[str, tuple[str, str, tuple[float, float]]] = {}


def check_effects(effects: dict) -> None:
    for name, strength in effects.items():
        if name not in EFFECTS:
            known = ", ".join(sorted(EFFECTS)) or "none yet"
            raise InputError(f"setting effects.{name}: unknown effect; known effects: {known}")
        lo, hi = EFFECTS[name][2]
        if not (isinstance(strength, float) and math.isfinite(strength) and lo <= strength <= hi):
            raise InputError(f"setting effects.{name} = {strength} must be a number in [{lo}, {hi}] "
                             f"({EFFECTS[name][1]})")
