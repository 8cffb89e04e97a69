"""``arrester discover``: name the effect missing from the model (dem/discovery.py)."""
from __future__ import annotations

import json
import sys

from dem.errors import InputError

from .dem_commands import _add_config_args, _log, _out_dir, _parse_range, _resolve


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


def settings_from_args(args):
    from dem.discovery import DEFAULT_LEVELS, DiscoverySettings
    from dem.effects import EFFECTS
    effects = tuple(e.strip() for e in args.effects.split(",") if e.strip()) if args.effects else tuple(EFFECTS)
    levels = {**DEFAULT_LEVELS, **parse_levels(args.levels)}
    return DiscoverySettings(friction_range=_parse_range(args.friction_range), friction_levels=args.friction_levels,
                             effects=effects, levels=levels, noise_seeds=args.noise_seeds,
                             design_seeds=args.design_seeds, effect_seeds=args.effect_seeds, bins=args.bins,
                             use_porosity=not args.ignore_porosity).check()


class _StageBar:
    """A tqdm bar per stage on a terminal."""

    def __init__(self):
        self.bar, self.stage = None, None
        self.enabled = sys.stderr.isatty()

    def __call__(self, stage, done, total):
        if not self.enabled:
            return
        from tqdm import tqdm
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, desc=stage, file=sys.stderr, unit="press")
        self.bar.n = done
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def run_discover(args) -> int:
    from dem.discovery import discover, load_tests
    tests = load_tests(args.measured)
    settings = settings_from_args(args)
    cfg = _resolve(args)
    out = _out_dir(args.out)
    bar = _StageBar()
    try:
        rep = discover(cfg, tests, out, settings, runs_dir=args.runs, beds_dir=args.beds, workers=args.workers,
                       scheduler=args.scheduler, log=_log, progress=bar, source=args.measured)
    finally:
        bar.close()
    _log(f"wrote {out / 'report.json'}, {out / 'report.md'} and {out / 'discovery.png'}")
    print(json.dumps({k: rep[k] for k in ("missing_effect", "strength", "gap_before", "gap_after", "runs")}))
    return 0


def register(sub) -> None:
    p = sub.add_parser("discover", help="find where simulation and measurement disagree and name the missing effect")
    p.add_argument("--measured", required=True,
                   help="long-form CSV: test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N[,porosity]")
    _add_config_args(p)
    p.add_argument("--effects", help="candidate effects, comma-separated (default: all)")
    p.add_argument("--levels", action="append", default=[], metavar="EFFECT=V1,V2,...",
                   help="strength levels of an effect's simulation design")
    p.add_argument("--friction-range", default="0.2:0.6", help="LO:HI of the baseline friction (default 0.2:0.6)")
    p.add_argument("--friction-levels", type=int, default=5, help="friction values of the design (default 5)")
    p.add_argument("--noise-seeds", type=int, default=2, help="extra packing seeds for the scatter (default 2)")
    p.add_argument("--design-seeds", type=int, default=1,
                   help="packings averaged in the design's baseline, 1 to noise seeds + 1 (default 1)")
    p.add_argument("--effect-seeds", type=int, default=1,
                   help="of those, the packings each effect level is pressed on, 1 to design seeds (default 1)")
    p.add_argument("--ignore-porosity", action="store_true",
                   help="score the force curves only, even when the file has a porosity column (beds are then "
                        "laid without the effects)")
    p.add_argument("--bins", type=int, default=6, help="residual bins per test (default 6)")
    p.add_argument("--runs", help="folder of cached runs shared between discoveries (default OUT/runs)")
    p.add_argument("--beds", help="folder of settled beds (default OUT/beds)")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", help="Dask distributed scheduler address")
    p.add_argument("--out", required=True)
    p.set_defaults(handler=run_discover)
