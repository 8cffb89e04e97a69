"""``arrester discover``: name the effect missing from the model (dem/discovery.py)."""
from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from dem.errors import InputError

from .dem_commands import _add_config_args, _log, _out_dir, _resolve


def parse_levels(items) -> dict:
    """--levels name=v1,v2,... -> {name: (v1, v2, ...)}"""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise InputError(f"--levels {item!r}: expected effect=v1,v2,..., e.g. rolling_resistance=0.05,0.2")
        name, values = item.split("=", 1)
        try:
            out[name.strip()] = tuple(float(v) for v in values.split(",") if v.strip())
        except ValueError:
            raise InputError(f"--levels {item!r}: the strengths must be numbers") from None
    return out


def parse_strengths(text: str) -> list[tuple[str, float]]:
    """'effect=value,effect=value' -> [(effect, value), ...] (an effect may repeat)."""
    out = []
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        name, sep, value = item.partition("=")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            raise InputError(f"{item!r}: expected effect=strength, e.g. rolling_resistance=0.6") from None
        if not sep:
            raise InputError(f"{item!r}: expected effect=strength, e.g. rolling_resistance=0.6")
    return out


DESIGNS = ("auto", "default", "tiny")


def design_name(args) -> str:
    """The --design asked for; auto: tiny on a tiny preset, or a config file built on one
    (``preset = "tiny"``), else default."""
    asked = getattr(args, "design", "auto")
    if asked != "auto":
        return asked
    from dem.config import base_preset_name
    from dem.discovery import design_for_preset
    return design_for_preset(base_preset_name(args.preset, args.config))


def discovery_settings(design: str = "default", scored_porosity: bool = False, *, friction_range=None,
                       friction_levels=None, effects=None, levels=None, noise_seeds=None, design_seeds=None,
                       effect_seeds=None, bins=None, use_porosity: bool = True):
    """DiscoverySettings of the command line and the workbench's Discover tab alike: the named
    design's settings (dem.discovery.design_settings: "default", or "tiny" with its laid design when
    scored_porosity), then every option given (None: the design's own), checked. friction_range:
    (lo, hi), lo == hi a friction measured on its own, kept fixed; levels: {effect: strengths} over
    the design's."""
    from dem.discovery import design_settings
    base = design_settings(design, scored_porosity)

    def given(value, default):
        return default if value is None else value

    return replace(base, friction_range=tuple(given(friction_range, base.friction_range)),
                   friction_levels=given(friction_levels, base.friction_levels),
                   effects=tuple(given(effects, base.effects)), levels={**base.levels, **(levels or {})},
                   noise_seeds=given(noise_seeds, base.noise_seeds),
                   design_seeds=given(design_seeds, base.design_seeds),
                   effect_seeds=given(effect_seeds, base.effect_seeds), bins=given(bins, base.bins),
                   use_porosity=bool(use_porosity)).check()


def settings_from_args(args, tests=None):
    """DiscoverySettings from the command line (discovery_settings): the --design's settings, with
    the laid design when the measured tests give porosities that are scored, then every option given
    explicitly."""
    from dem.config import SETTINGS, parse_range
    scored_porosity = bool(tests) and any(t.porosity is not None for t in tests) and not args.ignore_porosity
    effects = tuple(e.strip() for e in args.effects.split(",") if e.strip()) if args.effects else None
    friction_range = (parse_range(args.friction_range, "--friction-range", setting="friction", fixed_as="--friction")
                      if args.friction_range else None)
    fixed = getattr(args, "friction", None)
    if fixed is not None:
        if args.friction_range:
            raise InputError("--friction and --friction-range: give one (--friction fixes a friction measured on "
                             "its own; --friction-range calibrates it)")
        s = SETTINGS["friction"]
        if not s.within(fixed):
            raise InputError(f"--friction {fixed:g}: need a friction coefficient {s.bounds_text()}, "
                             f"e.g. --friction {s.default:g}")
        friction_range = (float(fixed), float(fixed))
    return discovery_settings(design_name(args), scored_porosity, friction_range=friction_range,
                              friction_levels=args.friction_levels, effects=effects, levels=parse_levels(args.levels),
                              noise_seeds=args.noise_seeds, design_seeds=args.design_seeds,
                              effect_seeds=args.effect_seeds, bins=args.bins, use_porosity=not args.ignore_porosity)


class _StageBar:
    """A tqdm bar per stage on a terminal."""

    def __init__(self):
        self.bar, self.stage = None, None
        self.enabled = sys.stderr.isatty()

    def __call__(self, stage, done, total, unit="press"):
        if not self.enabled:
            return
        from tqdm import tqdm
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, desc=stage, file=sys.stderr, unit=unit)
        self.bar.n = done
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def run_discover(args) -> int:
    from dem.discovery import discover, load_tests
    tests = load_tests(args.measured)
    settings = settings_from_args(args, tests)
    cfg = _resolve(args)
    if getattr(args, "design", "auto") == "auto":
        _log(f"design: {design_name(args)} (--design auto; give --design default or tiny to choose)")
    # the beds beside the cached runs they were laid for (as synthesize keeps them), unless told
    beds = args.beds or (Path(args.runs) / "beds" if args.runs else None)
    if args.plan:  # what the run would simulate, nothing run and nothing written
        from dem.discovery import Discovery
        out = Path(args.out)
        print(json.dumps(Discovery(cfg, tests, settings, out, runs_dir=args.runs, beds_dir=beds,
                                    source=args.measured).plan()))
        return 0
    out = _out_dir(args.out)
    bar = _StageBar()
    try:
        rep = discover(cfg, tests, out, settings, runs_dir=args.runs, beds_dir=beds, workers=args.workers,
                       scheduler=args.scheduler, log=_log, progress=bar, source=args.measured)
    finally:
        bar.close()
    _log(f"wrote {out / 'report.json'}, {out / 'report.md'} and {out / 'discovery.png'}")
    print(json.dumps({k: rep[k] for k in ("missing_effect", "strength", "gap_before", "gap_after", "runs")}))
    return 0


def parse_conditions(text: str) -> list[tuple[float, float, float]]:
    """'v:h:depth,...' (plate velocity [m/s], layer thickness [m], press depth [m]) -> a list of them."""
    out = []
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        try:
            v, h, depth = (float(x) for x in item.split(":"))
        except ValueError:
            raise InputError(f"--conditions {item!r}: expected velocity_m_s:thickness_m:depth_m, "
                             "e.g. 0.2:0.06:0.002") from None
        from dem.config import SETTINGS
        speed, layer = SETTINGS["plate_velocity"], SETTINGS["layer_thickness"]
        if not (speed.within(v) and layer.within(h) and 0 < depth < 0.5 * h):
            raise InputError(f"--conditions {item!r}: need a plate speed {speed.bounds_text()}, a layer thickness "
                             f"{layer.bounds_text()} and a press depth [m] below half of it")
        out.append((v, h, depth))
    if not out:
        raise InputError("--conditions: give at least one velocity_m_s:thickness_m:depth_m")
    return out


def run_synthesize(args) -> int:
    """A long-form 'measured' file made by the engine with effects hidden in it (dem.discovery.synthesize)."""
    from dem.config import apply_overrides
    from dem.discovery import synthesize
    hidden = parse_strengths(args.hidden)
    cfg = _resolve(args)
    cfg = apply_overrides(cfg, [f"effects.{n}={v}" for n, v in hidden]).check()  # names and strengths checked
    conditions = parse_conditions(args.conditions)
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--seeds {args.seeds!r}: expected packing seeds, e.g. 77,78,79") from None
    if not seeds:
        raise InputError("--seeds: give at least one packing seed")
    if not 0 <= args.noise < 0.5:
        raise InputError(f"--noise {args.noise:g}: a fraction of each test's largest force in [0, 0.5)")
    if args.points < 5:
        raise InputError(f"--points {args.points}: a test needs at least 5")
    out = Path(args.out)
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; give the CSV file to write")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(args.runs) if args.runs else out.parent / f"{out.stem}_runs"
    synthesize(cfg, conditions, out, effects={}, seed=seeds, noise=args.noise, points=args.points,
               runs_dir=work, beds_dir=args.beds or work / "beds", workers=args.workers, rng_seed=args.rng_seed,
               log=_log, base_force=args.base_force)
    _log(f"wrote {out}: {len(conditions) * len(seeds)} tests; hidden effects: "
         + (", ".join(f"{n} = {v:g}" for n, v in hidden) or "none") + " (the file names none of them)")
    if not cfg.laying_effects:
        _log("the beds were laid without the effects, so the file has no porosity column (a plain bed's porosity "
             "says nothing of them) and discover scores its force curves; --set laying_effects=true lays the "
             "beds with the effects and writes their porosities")
    print(json.dumps({"measured": str(out), "tests": len(conditions) * len(seeds), "hidden": dict(hidden),
                      "laying_effects": cfg.laying_effects}))
    return 0


def register(sub) -> None:
    p = sub.add_parser("discover", help="find where simulation and measurement disagree and name the missing effect")
    p.add_argument("--measured", required=True,
                   help="long-form CSV: test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N"
                        "[,porosity][,base_force_N] (base_force_N: the box floor's load at each sample)")
    _add_config_args(p)
    p.add_argument("--effects", help="candidate effects, comma-separated (default: all)")
    p.add_argument("--levels", action="append", default=[], metavar="EFFECT=V1,V2,...",
                   help="strength levels of an effect's simulation design")
    p.add_argument("--design", choices=DESIGNS, default="auto",
                   help="the simulation design's settings before the options below: auto (tiny on the tiny "
                        "presets and configs built on them, else default), default (5 frictions "
                        "over 0.2-0.6, one packing, 3 levels per effect) or tiny (the tiny scene's: 4 frictions, "
                        "3 packings, its levels; with scored porosities 5 frictions over 0.1-0.6; docs/discovery.md)")
    p.add_argument("--friction-range", default=None, help="LO:HI of the baseline friction (default 0.2:0.6)")
    p.add_argument("--friction", type=float, default=None,
                   help="a friction measured on its own (tilting or shear test): kept fixed, not calibrated; "
                        "the candidates fit their strength alone, so an effect that moves the force level is "
                        "not taken up by the friction")
    p.add_argument("--friction-levels", type=int, default=None, help="friction values of the design (default 5)")
    p.add_argument("--noise-seeds", type=int, default=None, help="extra packing seeds for the scatter (default 2)")
    p.add_argument("--design-seeds", type=int, default=None,
                   help="packings averaged in the design's baseline, 1 to noise seeds + 1 (default 1)")
    p.add_argument("--effect-seeds", type=int, default=None,
                   help="of those, the packings each effect level is pressed on, 1 to design seeds (default 1)")
    p.add_argument("--ignore-porosity", action="store_true",
                   help="score the force curves only, even when the file has a porosity column (beds are then "
                        "laid without the effects)")
    p.add_argument("--bins", type=int, default=None, help="residual bins per test (default 6)")
    p.add_argument("--runs", help="folder of cached runs shared between discoveries (default OUT/runs)")
    p.add_argument("--beds", help="folder of settled beds (default RUNS/beds with --runs, else OUT/beds)")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", help="Dask distributed scheduler address")
    p.add_argument("--out", required=True)
    p.add_argument("--plan", action="store_true",
                   help="print what the run would simulate (the design's presses, those still to run, the beds "
                        "still to lay, the presses after the design at the least) as JSON and stop")
    p.set_defaults(handler=run_discover)

    from dem.discovery import TINY_CONDITIONS, TINY_MEASURED_SEEDS
    q = sub.add_parser("synthesize", help="a measured file made by the engine with an effect hidden in it "
                                          "(to test discover)")
    _add_config_args(q)
    q.add_argument("--hidden", default="", metavar="EFFECT=STRENGTH,...",
                   help="effects switched on while pressing (and laying, with --set laying_effects=true); "
                        "default none: a negative control")
    q.add_argument("--conditions", default=",".join(":".join(f"{x:g}" for x in c) for c in TINY_CONDITIONS),
                   help="velocity_m_s:thickness_m:depth_m,... (default: the tiny scene's three)")
    q.add_argument("--seeds", default=",".join(map(str, TINY_MEASURED_SEEDS)),
                   help="packing seeds, one repeat of every condition on each (default 77,78,79; the "
                        "workflow's own packings are the config's seed plus multiples of 1000)")
    q.add_argument("--noise", type=float, default=0.02,
                   help="Gaussian noise, a fraction of each test's largest force (default 0.02)")
    q.add_argument("--points", type=int, default=40, help="samples per test (default 40)")
    q.add_argument("--rng-seed", type=int, default=0, help="seed of the noise (default 0)")
    q.add_argument("--base-force", action="store_true",
                   help="also the box floor's load (column base_force_N), as a load cell under the box measures it")
    q.add_argument("--runs", help="folder of cached runs (default: beside the CSV)")
    q.add_argument("--beds", help="folder of settled beds (default: RUNS/beds)")
    q.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    q.add_argument("--out", required=True, help="the CSV to write")
    q.set_defaults(handler=run_synthesize)
