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


LIVE, PRESS, BED = "live", "press", "bed"
"""When a setting takes effect: LIVE at the running test's next step (the workbench's sliders),
PRESS at the next press, also of a loaded bed, BED only on a new bed (a loaded bed keeps its own)."""


@dataclass(frozen=True)
class Setting:
    """One setting of CompressionConfig, described once: every surface reads it from here (the
    command line's --set and flags, the workbench's sliders and limits, Material's defaults, the
    validation messages).

    default: its value in a new CompressionConfig; unit: SI unit ("" for a pure number); bounds:
    (lo, hi) every value (each element of a tuple) lies in, None on a side without a bound; open:
    whether lo and hi are themselves excluded; applies: LIVE, PRESS or BED; help: one line;
    fallback: a negative value stands for that other setting's value (bounds hold for values >= 0);
    slider: (lo, hi, step) of the workbench's slider in SI units, inside the bounds; shown: (unit,
    factor from SI) the workbench shows it in."""

    name: str
    default: object
    unit: str
    bounds: tuple | None
    applies: str
    help: str
    open: tuple = (False, False)
    fallback: str | None = None
    slider: tuple | None = None
    shown: tuple = ("", 1.0)

    @property
    def kind(self) -> type:
        """The Python type of one value: float for tuples, else the default's own."""
        return float if isinstance(self.default, tuple) else type(self.default)

    def within(self, x) -> bool:
        """Whether one value x (a tuple's element) is a valid value of this setting."""
        if self.kind in (float, int):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                return False
            if self.kind is int and not isinstance(x, int):
                return False
            if self.fallback and x < 0:
                return True
        if self.bounds is None:
            return True
        lo, hi = self.bounds
        (lo_open, hi_open) = self.open
        return ((lo is None or (x > lo if lo_open else x >= lo))
                and (hi is None or (x < hi if hi_open else x <= hi)))

    def bounds_text(self, with_unit: bool = True) -> str:
        """The bounds in words, with the unit unless with_unit is False, e.g. '> 0 and < 1 m/s'."""
        if self.bounds is None:
            return "any value"
        lo, hi = self.bounds
        parts = []
        if lo is not None:
            parts.append(f"{'>' if self.open[0] else '>='} {lo:g}")
        if hi is not None:
            parts.append(f"{'<' if self.open[1] else '<='} {hi:g}")
        text = " and ".join(parts) + (f" {self.unit}" if self.unit and with_unit else "")
        if self.kind is int:
            text = f"a whole number {text}"
        if self.fallback:
            text += f", or negative for the {self.fallback}"
        return text

    def check(self, value, source: str = "setting"):
        """value when every element is within the bounds, else InputError naming the setting, its
        bounds and a value that works (the default); source: what gave the value, "setting" or the
        option's prefix ("--" for --name)."""
        values = value if isinstance(value, tuple) else (value,)
        if not all(self.within(x) for x in values):
            flag = source.endswith("-")
            label = f"{source}{self.name}" if flag else f"{source} {self.name}"
            works = f"{label} {_flag_value(self.default)}" if flag else f"{self.name}={_flag_value(self.default)}"
            raise InputError(f"{label} = {_fmt(value)} must be {self.bounds_text()} ({self.help}); e.g. {works}")
        return value

    def parse(self, text, source: str = "setting"):
        """A value of this setting from text (or a number), checked."""
        return self.check(_coerce(self.name, text, source), source)


def _setting(default, unit, bounds, applies, help, **kw):
    """A CompressionConfig field with its Setting description as metadata."""
    meta = {"setting": dict(unit=unit, bounds=bounds, applies=applies, help=help, **kw)}
    if isinstance(default, dict):
        return field(default_factory=dict, metadata=meta)
    return field(default=default, metadata=meta)


POSITIVE = (0.0, None)
OPEN_LOW = (True, False)
FRICTION_BOUNDS = (0.0, 2.0)
"""Every friction coefficient's valid range: the pebbles', the walls', the laying's and the side walls'
effect (dem.effects)."""


@dataclass(frozen=True)
class CompressionConfig:
    """The compression test (paper sections 3-5). SI units: m, s, kg, N. Each field's Setting
    (SETTINGS[name]) gives its unit, bounds, help and when it takes effect."""

    seed: int = _setting(1, "", (0, None), BED, "packing seed of the rainfall")
    # rig
    box_size: tuple = _setting((0.343, 0.236, 0.1635), "m", POSITIVE, BED, "box length, width and height",
                               open=OPEN_LOW)
    plate_size: tuple = _setting((0.1, 0.1), "m", POSITIVE, PRESS, "plate length and width", open=OPEN_LOW)
    plate_thickness: float = _setting(0.01, "m", POSITIVE, PRESS, "plate slab thickness", open=OPEN_LOW)
    plate_velocity: float = _setting(
        PAPER_PLATE_VELOCITY, "m/s", (0.0, 1.0), LIVE,
        "the plate's downward speed; the paper's 200 mm/min = 0.00333 m/s", open=(True, True),
        slider=(0.5e-3, 40e-3, 0.1e-3), shown=("mm/s", 1e3))
    press_depth: float = _setting(0.0042, "m", POSITIVE, PRESS, "plate travel into the bed, below layer_thickness",
                                  open=OPEN_LOW)
    # bed
    layer_thickness: float = _setting(0.0885, "m", (0.0, 1.0), BED,
                                      "bed thickness after the trim, below the box height", open=(True, True),
                                      slider=(0.010, 0.5, 0.5e-3), shown=("mm", 1e3))
    n_main: int = _setting(4, "", (1, 40), BED, "balls along a pebble's main axis", slider=(1, 15, 1))
    library: str = _setting("", "", None, BED, "folder of template JSON files; empty: the bundled library")
    n_templates: int = _setting(50, "", (1, None), BED, "templates drawn from the library")
    grid_spacing: float = _setting(0.030, "m", POSITIVE, BED, "rainfall grid spacing", open=OPEN_LOW)
    max_clumps: int = _setting(0, "", (0, None), BED,
                               "most pebbles rained; 0: as many as fill the box to the layer plus a margin")
    # material: element stiffnesses combine in series. The paper prints "shear and normal stiffness
    # 2.4e7 and 4.8e6 N/m"; we keep its normal stiffness and take ks = kn / 2 (ks > kn would mean a
    # negative Poisson ratio); the same model as the YADE peer scripts of docs/validation.md. See docs/compression.md.
    kn: float = _setting(4.8e6, "N/m", POSITIVE, PRESS, "element normal stiffness, combined in series per contact",
                         open=OPEN_LOW)
    ks: float = _setting(2.4e6, "N/m", POSITIVE, PRESS, "element shear stiffness, combined in series per contact",
                         open=OPEN_LOW)
    friction: float = _setting(0.4, "", FRICTION_BOUNDS, LIVE, "Coulomb friction coefficient of the pebbles",
                               slider=(0.0, 1.0, 0.01))
    wall_friction: float = _setting(-1.0, "", FRICTION_BOUNDS, PRESS,
                                    "friction coefficient of every wall and the plate against the pebbles; "
                                    "effects.wall_friction sets the four side walls alone", fallback="friction")
    rain_friction: float = _setting(0.1, "", FRICTION_BOUNDS, BED,
                                    "friction while the bed is rained and settled (a looser bed above)",
                                    fallback="friction")
    density: float = _setting(2777.0, "kg/m3", POSITIVE, BED, "pebble density", open=OPEN_LOW)
    damping: float = _setting(0.7, "", (0.0, 1.0), LIVE, "Cundall local damping coefficient alpha",
                              open=(False, True), slider=(0.0, 0.95, 0.01))
    rain_damping: float = _setting(-1.0, "", (0.0, 1.0), BED,
                                   "local damping while the bed is rained and settled (a lower one lets the "
                                   "contact law, not the numerics, decide how falling pebbles come to rest)",
                                   open=(False, True), fallback="damping")
    # numerics
    dt_safety: float = _setting(0.3, "", (0.0, 1.0), PRESS, "time step as a fraction of the critical step",
                                open=OPEN_LOW)
    rain_density_scale: float = _setting(6.0, "", POSITIVE, BED,
                                         "density factor while the bed is laid (weight and inertia: impact "
                                         "overlaps grow as its square root, docs/engine.md \"Laying\")",
                                         open=OPEN_LOW)
    press_mass_scale: float = _setting(100.0, "", POSITIVE, PRESS, "inertia factor while pressing, weight unchanged",
                                       open=OPEN_LOW)
    settle_ratio: float = _setting(0.05, "", POSITIVE, BED,
                                   "settled when mean unbalanced over mean contact force is below this",
                                   open=OPEN_LOW)
    settle_speed: float = _setting(0.02, "m/s", POSITIVE, BED, "settled when no pebble moves faster",
                                   open=OPEN_LOW)
    settle_max_time: float = _setting(0.5, "s", POSITIVE, BED, "simulated time per settling stage at most",
                                      open=OPEN_LOW)
    sample_interval: float = _setting(2e-5, "m", POSITIVE, PRESS, "plate travel between force samples",
                                      open=OPEN_LOW)
    seating_force: float = _setting(0.0, "N", POSITIVE, PRESS,
                                    "the displacement's zero is where the plate first carries this force; "
                                    "0: at first touch")
    porosity_voxel: float = _setting(5e-4, "m", POSITIVE, BED, "voxel size of the porosity measurement",
                                     open=OPEN_LOW)
    effects: dict = _setting({}, "", None, PRESS, "optional effects, effects.<name> = strength (dem/effects.py)")
    # the effects act while the bed is laid (rainfall, settling) too, as a material's own would;
    # rig_compliance acts on the record only. False: beds are laid without them (dem/effects.py)
    laying_effects: bool = _setting(False, "", None, BED, "the effects act while the bed is laid too")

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
        """Raise InputError naming the first bad setting: its bounds (SETTINGS), then the checks
        between settings."""
        if len(self.box_size) != 3 or len(self.plate_size) != 2:
            raise InputError("setting box_size needs 3 values [m] and plate_size 2 values [m]")
        for name, s in SETTINGS.items():
            s.check(getattr(self, name))
        if self.layer_thickness >= self.box_size[2]:
            bx, by, _ = self.box_size
            raise InputError(f"setting layer_thickness = {self.layer_thickness} m is not below the box "
                             f"height {self.box_size[2]} m: choose a thinner layer or a taller box, e.g. "
                             f"--set box_size={bx:g},{by:g},{round(1.6 * self.layer_thickness, 4):g}")
        if self.plate_size[0] > self.box_size[0] or self.plate_size[1] > self.box_size[1]:
            raise InputError(f"setting plate_size = {list(self.plate_size)} m is larger than the box "
                             f"{list(self.box_size[:2])} m")
        if self.press_depth >= self.layer_thickness:
            raise InputError(f"setting press_depth = {self.press_depth} m must be smaller than layer_thickness "
                             f"= {self.layer_thickness} m, e.g. press_depth={self.layer_thickness / 20:.3g}")
        if self.library and not Path(self.library).is_dir():
            raise InputError(f"setting library = {self.library!r}: no such folder of templates")
        from .effects import check_effects
        check_effects(self.effects)
        return self


SETTINGS: dict[str, Setting] = {
    f.name: Setting(name=f.name, default=f.default if f.default is not dataclasses.MISSING else f.default_factory(),
                    **f.metadata["setting"])
    for f in fields(CompressionConfig)}
"""Every setting of CompressionConfig by name, in field order."""


WHEN_TEXT = {LIVE: "at the running test's next step (a workbench slider moves it)",
             PRESS: "at the next press, also of a loaded bed",
             BED: "on a new bed only: a loaded bed refuses another value"}
"""What LIVE, PRESS and BED mean, for the reference table."""


def settings_reference() -> str:
    """Every setting as a Markdown table (name, default, unit, valid values, when it applies, help),
    written from SETTINGS: `arrester settings` prints it, docs/settings.md is it."""
    lines = ["# Settings", "",
             "Every setting of the compression test, as `--set name=value`, a TOML file's `name = value` "
             "or the workbench's sliders take it. Written by `arrester settings` from dem/config.py "
             "(`SETTINGS`); do not edit by hand.", "",
             "Applies: " + "; ".join(f"**{k}**, {v}" for k, v in WHEN_TEXT.items()) + ".", "",
             "| setting | default | unit | valid values | applies | what it is |",
             "|---|---|---|---|---|---|"]
    for name, s in SETTINGS.items():
        valid = s.bounds_text(with_unit=False) if s.bounds is not None else \
            {bool: "true or false", dict: "name = strength pairs"}.get(s.kind, "any")
        default = _flag_value(s.default) if s.default not in ("", {}) else "(empty)"
        lines.append(f"| `{name}` | {default} | {s.unit or '-'} | {valid} | {s.applies} | "
                     f"{s.help.replace('|', '/')} |")
    from .effects import EFFECTS
    lines += ["", "## Effects", "",
              "`effects.<name> = strength` (`--set effects.<name>=strength`; a TOML file's `[effects]` table) "
              "switches on an optional effect while pressing; 0 is off (dem/effects.py, docs/engine.md).", "",
              "| effect | strength | valid values | what it is |", "|---|---|---|---|"]
    for name, (what, unit, (lo, hi)) in EFFECTS.items():
        lines.append(f"| `effects.{name}` | {unit} | >= {lo:g} and <= {hi:g} | {what} |")
    return "\n".join(lines) + "\n"


def settings_applied(when: str) -> tuple[str, ...]:
    """The names of the settings that take effect `when` (LIVE, PRESS or BED), in field order."""
    return tuple(n for n, s in SETTINGS.items() if s.applies == when)


def effective(values: dict, name: str, base: dict | None = None):
    """The value a setting acts with: a negative value of a setting with a fallback stands for the
    fallback's value, read from base (default: values itself)."""
    v = values.get(name, SETTINGS[name].default)
    fb = SETTINGS[name].fallback
    if fb and v < 0:
        return (base or values).get(fb, SETTINGS[fb].default)
    return v


def laid_with(values: dict) -> dict:
    """The effects a bed of these settings is laid with (laying_effects, rig_compliance never):
    {name: strength}, empty when none."""
    if not values.get("laying_effects", False):
        return {}
    return {k: float(v) for k, v in sorted((values.get("effects") or {}).items()) if k != "rig_compliance" and v}


def bed_mismatches(cfg: "CompressionConfig", saved: dict) -> list[str]:
    """The BED settings in which cfg differs from a saved bed's settings (saved: its config dict;
    a setting it lacks counts as its default), each as a sentence. A negative fallback compares by
    the value it stands for on the bed (rain_friction = -1 with any friction fits a bed laid with its
    own friction: friction is a press setting); laying_effects compares by the effects the bed is laid
    with (laid_with)."""
    now = cfg.to_dict()
    out = []
    for name in settings_applied(BED):
        if name == "laying_effects":
            a, b = laid_with(saved), laid_with(now)
            if a != b:
                out.append(f"laid with the effects {a or 'none'}, not {b or 'none'} (laying_effects)")
            continue
        was = saved.get(name, SETTINGS[name].default)
        was = list(was) if isinstance(was, tuple) else was
        if effective(now, name, saved) != effective(saved, name):
            out.append(f"laid with {name} = {_fmt(was)}, not {_fmt(now[name])} ({SETTINGS[name].help})")
    return out


def parse_range(text: str, option: str, setting: str | None = None, fixed_as: str | None = None,
                example: str = "0.2:0.6") -> tuple[float, float]:
    """'LO:HI' -> (lo, hi) with LO < HI, both within the bounds of `setting` (a SETTINGS name) when
    given. One value X (or X:X) is a value fixed at X, (X, X): fixed_as=None refuses it (a range is
    needed), fixed_as="" takes it, and fixed_as="--opt" refuses it and names the option that fixes a
    value. option names the source in messages."""
    parts = [p.strip() for p in str(text).split(":")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(math.isfinite(v) for v in values):
        alt = ", or one value, kept fixed, e.g. 0.4" if fixed_as == "" else ""
        raise InputError(f"{option} {text!r}: expected LO:HI, e.g. {example}{alt}")
    lo, hi = values[0], values[-1]
    if lo > hi:
        raise InputError(f"{option} {text}: need LO < HI, e.g. {hi:g}:{lo:g}")
    if lo == hi and fixed_as is None:
        raise InputError(f"{option} {text}: need LO < HI, e.g. {example}")
    if lo == hi and fixed_as:
        what = f"a {setting}" if setting else "a value"
        raise InputError(f"{option} {text}: LO = HI; give {what} measured on its own as {fixed_as} {lo:g}")
    if setting is not None:
        s = SETTINGS[setting]
        for v in (lo, hi):
            if not s.within(v):
                raise InputError(f"{option} {text}: {setting} must be {s.bounds_text()} ({s.help})")
    return lo, hi


def _fmt(v):
    if isinstance(v, tuple):
        v = list(v)
    return json.dumps(v) if not isinstance(v, float) else repr(v)


def _flag_value(v) -> str:
    """v as written after --set name=."""
    if isinstance(v, (tuple, list)):
        return ",".join(f"{x:g}" for x in v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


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
# It is laid as the quick preset is, at the same rain friction (0.1) and the same impact overlaps: an
# impact's overlap goes as v sqrt(m / k), so a density scale of 0.125 on its 48x softer contacts gives
# the quick preset's sqrt(6 / 4.8e6) (and its laying step). A scale below 1 is the same device as
# above it: weight and inertia together, a fall unchanged. At 0.5, pebbles that slid or tipped off the
# heap crossed the laying's overlap bound on two packings of eight (0.13, seed 5007; 0.138, seed 5008
# with a frictionless rainfall, whose pile flowed at up to 0.45 m/s).
TINY_SCENE = ("box_size=0.06,0.06,0.11", "plate_size=0.058,0.058", "layer_thickness=0.06", "kn=1e5", "ks=5e4",
              "rain_friction=0.1", "seating_force=40", "plate_velocity=0.2", "press_depth=0.002",
              "settle_max_time=0.3", "press_mass_scale=1", "rain_density_scale=0.125")
# The tiny scene poured as a real gravel is: with friction and little numerical damping, every effect
# acting while the bed is laid, so that the contact law decides how the falling pebbles come to rest
# (the ``tiny_poured`` preset; contact dashpots loosen this bed: docs/discovery_findings.md, "A bed poured
# as gravel is").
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
