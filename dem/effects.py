"""Optional physical effects beyond the paper's linear model, switched on as ``effects.<name>``.

Each entry: name -> (description, unit of its strength, allowed range). Strength 0 (or the name
absent) is off and the engine computes exactly what it computes without the effect. The effects act
while pressing (CompressionTest.start_press), on a bed built or loaded without them, so a bed does not
depend on them; with the setting ``laying_effects = true`` they act while the bed is laid as well
(rainfall and settling; rig_compliance never), and dem/studies.py's bed keys then hold them. Equations: docs/engine.md,
"Optional effects".
"""
from __future__ import annotations

import math

from .config import FRICTION_BOUNDS
from .errors import InputError

EFFECTS: dict[str, tuple[str, str, tuple[float, float]]] = {
    "viscous_damping": ("normal and shear contact dashpots c = 2 beta sqrt(m_eff k)",
                        "critical damping ratio beta", (0.0, 0.99)),
    "rig_compliance": ("the test machine's stiffness: measured displacement = plate travel + F / k_rig",
                       "k_rig [N/m]", (0.0, 1e12)),
    "wall_friction": ("Coulomb friction coefficient of the box's four side walls (not floor, not plate)",
                      "friction coefficient", FRICTION_BOUNDS),
    "rolling_resistance": ("elastic-plastic rolling spring (Ai et al. 2011, type C)",
                           "rolling friction coefficient mu_r", (0.0, 1.0)),
    "hertz_contact": ("Hertz-Mindlin springs instead of the linear kn, ks (Poisson ratio 0.25)",
                      "shear modulus of pebbles and walls [Pa]", (0.0, 1e12)),
}


def strength(effects: dict, name: str) -> float:
    """The strength of an effect in a config's effects mapping (0.0: off)."""
    return float(effects.get(name, 0.0))


def check_effects(effects: dict) -> None:
    for name, strength in effects.items():
        if name not in EFFECTS:
            known = ", ".join(sorted(EFFECTS)) or "none yet"
            raise InputError(f"setting effects.{name}: unknown effect; known effects: {known}")
        lo, hi = EFFECTS[name][2]
        if not (isinstance(strength, float) and math.isfinite(strength) and lo <= strength <= hi):
            raise InputError(f"setting effects.{name} = {strength} must be a number in [{lo}, {hi}] "
                             f"({EFFECTS[name][1]})")
