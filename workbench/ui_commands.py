"""``arrester ui``: the browser workbench, or its default scene run headless."""
from __future__ import annotations

from pathlib import Path

from dem.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("ui", help="serve the browser workbench on localhost (or run it headless)",
                       description="Serve the DEM workbench on http://HOST:PORT. It opens on a settled "
                                   "quick-preset bed, ready to press. --headless runs the same scene "
                                   "(press, export) without a browser.")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--headless", action="store_true",
                   help="no server: press the default bed and write force_displacement.csv, summary.json "
                        "and the plot into --out")
    p.add_argument("--out", default="arrester_workbench",
                   help="work folder: exports, saved beds and uploads (default ./arrester_workbench)")
    p.add_argument("--scene", default="quick", choices=("quick", "tiny"),
                   help="embedded scene: quick (default) or tiny (16 clumps, for checks)")
    p.add_argument("--threads", type=int, default=None,
                   help="Numba threads of the simulation thread (default: every core but one while a browser "
                        "is served, so that the page and the UI keep a core; all cores headless)")
    p.add_argument("--bed", default=None,
                   help="settled bed checkpoint to open (default: the embedded quick-preset bed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a quick-preset setting (repeatable); bed settings build a new bed")
    p.set_defaults(handler=run_ui)


def run_ui(args) -> int:
    from .app import default_config, run_headless, serve

    if not 0 < args.port < 65536:
        raise InputError(f"--port must be from 1 to 65535, got {args.port}")
    if args.bed is not None and not Path(args.bed).is_file():
        raise InputError(f"--bed {args.bed}: no such bed checkpoint")
    cfg = default_config(args.overrides, scene=args.scene)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    if args.headless:
        run_headless(cfg, out=out, bed=args.bed, scene=args.scene, threads=args.threads)
        return 0
    serve(cfg, host=args.host, port=args.port, work_dir=out, bed=args.bed, scene=args.scene, threads=args.threads)
    return 0
