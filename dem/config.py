"""Settings of the compression test: a frozen dataclass read from TOML, checked before any run.

Every field can be overridden with ``key=value`` (``--set`` on the command line); unknown keys are
errors. ``effects.<name> = strength`` switches on an optional physical effect (see dem/effects.py).
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python < 3.11
    import tomli as tomllib

from .errors import InputError

# The paper's test speed, 200 mm/min, in m/s.
PAPER_PLATE_VELOCITY = 0.2 / 60.0


@dataclass(frozen=True)
class CompressionConfig:
    """The compression test (paper sections 3-5). SI units: m, s, kg, N."""

    seed: int = 1
    # rig
    box_size: tuple = (0.343, 0.236, 0.1635)
    plate_size: tuple = (0.1, 0.1)
    plate_thickness: float = 0.01
    plate_velocity: float = PAPER_PLATE_VELOCITY
    press_depth: float = 0.0042
    # bed
    layer_thickness: float = 0.0885
    n_main: int = 4
    library: str = ""            # folder of template JSON files; "" = the bundled library
    n_templates: int = 50
    grid_spacing: float = 0.030  # rainfall grid [m]
    max_clumps: int = 0          # 0: as many as fill the box to the layer thickness plus a margin
    # material: element stiffnesses combine in series. The paper prints "shear and normal stiffness
    # 2.4e7 and 4.8e6 N/m"; we keep its normal stiffness and take ks = kn / 2 (ks > kn would mean a
    # negative Poisson ratio); the same model as the YADE peer in shared/bench. See docs/compression.md.
    kn: float = 4.8e6
    ks: float = 2.4e6
    friction: float = 0.4
    wall_friction: float = -1.0  # < 0: the pebbles' friction
    rain_friction: float = 0.1   # friction while raining and settling (a looser bed above); < 0: the pebbles' friction
    density: float = 2777.0
    damping: float = 0.7
    rain_damping: float = -1.0   # local damping while raining and settling; < 0: damping (a lower one lets
                                 # the contact law, not the numerics, decide how falling pebbles come to rest)
    # numerics
    dt_safety: float = 0.3
    rain_density_scale: float = 6.0    # density x this while the bed is laid (weight and inertia: impact
                                       # overlaps grow as its square root, docs/engine.md "Laying")
    press_mass_scale: float = 100.0    # inertia x this while pressing, weight unchanged
    settle_ratio: float = 0.05         # settled when mean unbalanced / mean contact force is below
    settle_speed: float = 0.02         # ... and no clump moves faster [m/s]
    settle_max_time: float = 0.5       # [s] simulated, per settling stage
    sample_interval: float = 2e-5      # plate travel between force samples [m]
    seating_force: float = 0.0         # displacement zero where the plate first carries this force [N]; 0: at first touch
    porosity_voxel: float = 5e-4       # [m]
    effects: dict = field(default_factory=dict)
    # the effects act while the bed is laid (rainfall, settling) too, as a material's own would;
    # rig_compliance acts on the record only. False: beds are laid without them (dem/effects.py)
    laying_effects: bool = False

    def to_dict(self) -> dict:
        """Every setting by name, tuples as lists, the effects as a copy (a run's cache key hashes it)."""
        d = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, (dict, list)):
                v = copy.deepcopy(v)
            d[f.name] = v
        return d

    def to_toml(self) -> str:
        lines = ["# arrester compression test, resolved settings (SI units)"]
        for k, v in self.to_dict().items():
            if k != "effects":
                lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
        lines.append("[effects]")
        for k, v in sorted(self.effects.items()):
            lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"

    def check(self) -> "CompressionConfig":
        """Raise InputError naming the first bad setting."""
        def positive(name, allow_zero=False):
            v = getattr(self, name)
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x) \
                        or x < 0 or (x == 0 and not allow_zero):
                    raise InputError(f"setting {name} = {_fmt(v)} must be {'>= 0' if allow_zero else '> 0'}"
                                     " and finite")
        for name in ("box_size", "plate_size", "plate_thickness", "press_depth", "layer_thickness",
                     "grid_spacing", "kn", "ks", "density", "dt_safety", "rain_density_scale",
                     "press_mass_scale", "settle_ratio", "settle_speed", "settle_max_time",
                     "sample_interval", "porosity_voxel"):
            positive(name)
        positive("friction", allow_zero=True)
        positive("seating_force", allow_zero=True)
        if len(self.box_size) != 3 or len(self.plate_size) != 2:
            raise InputError("setting box_size needs 3 values [m] and plate_size 2 values [m]")
        if not (math.isfinite(self.plate_velocity) and self.plate_velocity > 0):
            raise InputError(f"setting plate_velocity = {_fmt(self.plate_velocity)} must be a positive "
                             "speed in m/s (the plate moves down; 200 mm/min = 0.00333)")
        if not 0 <= self.damping < 1:
            raise InputError(f"setting damping = {_fmt(self.damping)} must be in [0, 1)")
        if not (math.isfinite(self.rain_damping) and self.rain_damping < 1):
            raise InputError(f"setting rain_damping = {_fmt(self.rain_damping)} must be in [0, 1) "
                             "(or negative: the pressing damping)")
        if self.dt_safety > 1:
            raise InputError(f"setting dt_safety = {self.dt_safety} above 1 would be unstable")
        if self.layer_thickness >= self.box_size[2]:
            bx, by, _ = self.box_size
            raise InputError(f"setting layer_thickness = {self.layer_thickness} m is not below the box "
                             f"height {self.box_size[2]} m: choose a thinner layer or a taller box, e.g. "
                             f"--set box_size={bx:g},{by:g},{round(1.6 * self.layer_thickness, 4):g}")
        if self.plate_size[0] > self.box_size[0] or self.plate_size[1] > self.box_size[1]:
            raise InputError(f"setting plate_size = {list(self.plate_size)} m is larger than the box "
                             f"{list(self.box_size[:2])} m")
        if self.press_depth >= self.layer_thickness:
            raise InputError("setting press_depth must be smaller than layer_thickness")
        if not (isinstance(self.n_main, int) and 1 <= self.n_main <= 40):
            raise InputError(f"setting n_main = {self.n_main} must be an integer from 1 to 40")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise InputError(f"setting seed = {self.seed} must be a non-negative integer")
        if not (isinstance(self.n_templates, int) and self.n_templates >= 1):
            raise InputError("setting n_templates must be a positive integer")
        if not (isinstance(self.max_clumps, int) and self.max_clumps >= 0):
            raise InputError("setting max_clumps must be a non-negative integer")
        if self.library and not Path(self.library).is_dir():
            raise InputError(f"setting library = {self.library!r}: no such folder of templates")
        from .effects import check_effects
        check_effects(self.effects)
        return self


def _fmt(v):
    return json.dumps(v) if not isinstance(v, float) else repr(v)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


# The discovery workflow's tiny scene (docs/discovery.md, dem/discovery.py): overrides of the quick
# preset, the ``tiny`` preset.
# Its soft contacts are laid at half the true density (a scale below 1 is the same device as above it:
# weight and inertia together, a fall unchanged): pebbles tipping over onto a tip ball reach 0.07-0.08
# of its radius there and passed the laying's overlap bound at the true density (0.105 on one packing).
TINY_SCENE = ("box_size=0.06,0.06,0.11", "plate_size=0.058,0.058", "layer_thickness=0.06", "kn=1e5", "ks=5e4",
              "rain_friction=0", "seating_force=40", "plate_velocity=0.2", "press_depth=0.002",
              "settle_max_time=0.3", "press_mass_scale=1", "rain_density_scale=0.5")
# The tiny scene poured as a real gravel is: with friction and little numerical damping, every effect
# acting while the bed is laid, so that the contact law decides how the falling pebbles come to rest
# (the ``tiny_poured`` preset; contact dashpots loosen this bed, docs/discovery_studies.md, session 10).
TINY_POURED = ("laying_effects=true", "rain_friction=0.2", "rain_damping=0.05")

PRESETS = {
    # full scale, as the paper: ~7,000 pebbles, ~80,000 spheres
    "paper": {},
    # a smaller box and plate, same pebbles: about a minute on 2 cores (see docs/compression.md)
    "quick": {"box_size": (0.12, 0.10, 0.08), "plate_size": (0.05, 0.05), "layer_thickness": 0.04},
}


def _field_types():
    return {f.name: f for f in fields(CompressionConfig)}


def _coerce(name: str, value, source: str):
    fdef = _field_types().get(name)
    if fdef is None:
        raise InputError(f"{source}: unknown setting {name!r}; known settings: "
                         f"{', '.join(sorted(_field_types()))}, effects.<name>")
    default = fdef.default if fdef.default is not dataclasses.MISSING else None
    try:
        if isinstance(default, tuple):
            if isinstance(value, str):
                value = [float(x) for x in value.strip("[]() ").split(",")]
            return tuple(float(x) for x in value)
        if isinstance(default, bool):
            if isinstance(value, bool):
                return value
            word = str(value).strip().lower()
            if word not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError("not true or false")
            return word in ("true", "1", "yes")
        if isinstance(default, int):
            f = float(value)
            if f != int(f):
                raise ValueError("not an integer")
            return int(f)
        if isinstance(default, float):
            return float(value)
        if isinstance(default, str):
            return str(value)
    except (TypeError, ValueError):
        raise InputError(f"{source}: setting {name} = {value!r} is not a valid "
                         f"{type(default).__name__}") from None
    raise InputError(f"{source}: setting {name} cannot be set this way")


def from_mapping(d: dict, base: CompressionConfig | None = None, source: str = "config") -> CompressionConfig:
    """A config from a (TOML-like) mapping over base; unknown keys are errors."""
    base = base or CompressionConfig()
    changes, effects = {}, dict(base.effects)
    for key, value in d.items():
        if key == "effects":
            if not isinstance(value, dict):
                raise InputError(f"{source}: [effects] must be a table of name = strength")
            for name, strength in value.items():
                effects[name] = _effect_strength(name, strength, source)
        elif key == "preset":
            continue
        else:
            changes[key] = _coerce(key, value, source)
    return dataclasses.replace(base, **changes, effects=effects)


def _effect_strength(name, strength, source):
    try:
        s = float(strength)
    except (TypeError, ValueError):
        raise InputError(f"{source}: effects.{name} = {strength!r} is not a number") from None
    return s


# presets made of another preset and overrides
DERIVED_PRESETS = {"tiny": ("quick", TINY_SCENE), "tiny_poured": ("quick", TINY_SCENE + TINY_POURED)}
PRESET_NAMES = (*PRESETS, *DERIVED_PRESETS)


def preset(name: str) -> CompressionConfig:
    if name in DERIVED_PRESETS:
        base, overrides = DERIVED_PRESETS[name]
        return apply_overrides(preset(base), list(overrides))
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
    return from_mapping(PRESETS[name], source=f"preset {name}")


def load_config(path) -> CompressionConfig:
    """Read a TOML file (optionally naming ``preset = "quick"`` as its base)."""
    path = Path(path)
    try:
        d = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML file ({exc})") from None
    base = preset(d["preset"]) if "preset" in d else CompressionConfig()
    return from_mapping(d, base, source=str(path))


def apply_overrides(cfg: CompressionConfig, items, source: str = "--set") -> CompressionConfig:
    """Apply ``key=value`` strings (``effects.name=strength`` too); source names the option they
    came from in messages."""
    changes, effects = {}, {}
    for item in items or ():
        if "=" not in item:
            raise InputError(f"{source} {item!r}: expected key=value, e.g. {source} friction=0.3")
        key, value = (s.strip() for s in item.split("=", 1))
        if key.startswith("effects."):
            effects[key[len("effects."):]] = _effect_strength(key[len("effects."):], value, source)
        else:
            changes[key] = value
    out = from_mapping(changes, cfg, source=source)
    if effects:
        out = dataclasses.replace(out, effects={**out.effects, **effects})
    return out


def base_preset_name(preset_name=None, config_path=None):
    """The preset a scene is built on: preset_name, or the config file's ``preset`` key; None when
    there is none or the file cannot be read (resolve says why)."""
    if preset_name:
        return preset_name
    try:
        name = tomllib.loads(Path(config_path).read_text()).get("preset")
    except (OSError, TypeError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    return name if isinstance(name, str) else None


def resolve(preset_name=None, config_path=None, overrides=()) -> CompressionConfig:
    """preset or config file, then overrides, then checks."""
    if (preset_name is None) == (config_path is None):
        raise InputError("give exactly one of --preset NAME or --config FILE.toml")
    cfg = preset(preset_name) if preset_name else load_config(config_path)
    return apply_overrides(cfg, overrides).check()
