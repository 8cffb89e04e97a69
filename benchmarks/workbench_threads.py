"""Simulation speed of the workbench against its Numba threads, with and without a browser on the page.

    python benchmarks/workbench_threads.py [--threads 1,2] [--seconds 8] [--chromium /usr/bin/chromium]

For each thread count it opens the embedded quick-preset bed, presses it and prints the steps per
second over --seconds of pressing: first with no client, then with Chromium (Playwright, Debian's
chromium) showing the page on this machine. A parallel step waits for its slowest thread, so when the
page's renderer and the UI thread take a core, a simulation on every core slows far more than one on
every core but one (the default of `arrester ui`, workbench.app.serving_threads).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workbench.app import WorkbenchApp, make_controller  # noqa: E402


def steps_per_second(app: WorkbenchApp, seconds: float) -> float:
    ctl = app.controller
    ctl.press()
    ctl.wait_for(lambda f: f.phase == "pressing", 60)
    time.sleep(1.0)
    s0, t0 = ctl.latest().steps, time.monotonic()
    time.sleep(seconds)
    fr = ctl.latest()
    if fr.phase != "pressing":
        raise RuntimeError(f"the press ended within the measurement ({fr.phase}); shorten --seconds")
    return (fr.steps - s0) / (time.monotonic() - t0)


def measure(threads: int, seconds: float, chromium: str | None, port: int) -> float:
    with tempfile.TemporaryDirectory() as work:
        app = WorkbenchApp(make_controller(work_dir=work, threads=threads), port=port).start()
        try:
            app.controller.wait_for(lambda f: f.phase == "ready", 120)
            if chromium is None:
                return steps_per_second(app, seconds)
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(f"http://127.0.0.1:{app.port}")
                page.wait_for_timeout(5000)
                try:
                    return steps_per_second(app, seconds)
                finally:
                    browser.close()
        finally:
            app.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="1,2", help="Numba thread counts to try, comma separated")
    ap.add_argument("--seconds", type=float, default=8.0, help="seconds of pressing measured")
    ap.add_argument("--chromium", default=shutil.which("chromium"), help="browser binary (default: chromium on PATH)")
    ap.add_argument("--port", type=int, default=8131)
    args = ap.parse_args()
    rows = []
    for k in (int(x) for x in args.threads.split(",")):
        alone = measure(k, args.seconds, None, args.port)
        shown = measure(k, args.seconds, args.chromium, args.port) if args.chromium else float("nan")
        rows.append((k, alone, shown))
        print(f"threads {k}: {alone:,.0f} steps/s with no client, {shown:,.0f} with Chromium on the page", flush=True)
    print("\n| Numba threads | steps/s, no client | steps/s, Chromium on the page |\n|---|---|---|")
    for k, alone, shown in rows:
        print(f"| {k} | {alone:,.0f} | {shown:,.0f} |")


if __name__ == "__main__":
    main()
