"""Server-side cost of one workbench frame update at paper scale (no simulation: synthetic arrays).

About 7,000 clumps of 50 templates (~80,000 spheres) and 100,000 sphere contacts. Measures
  1. snapshot: building a Frame's force chains and contact counts from the contact arrays
     (what the simulation thread does per published frame),
  2. frame update: SceneView.update + status inside server.atomic() (what the UI thread does),
     with one real websocket client connected and draining messages,
and the update rate reached by a loop that pushes a new frame each time. Target: < 20 ms, >= 10 /s.

    python benchmarks/bench_frame_update.py [--clumps 7000] [--contacts 100000] [--seconds 5]
"""
from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import threading
import time
from types import SimpleNamespace

import numpy as np


def synthetic_bed(n_clumps: int, n_contacts: int, templates, rng):
    """Clump poses in the paper's box, sphere owners, and random neighbour contacts."""
    box = np.array([0.343, 0.236, 0.0885])
    tid = rng.integers(0, len(templates), n_clumps)
    pos = rng.uniform([0.01, 0.01, 0.005], box - 0.01, size=(n_clumps, 3))
    quat = rng.normal(size=(n_clumps, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    counts = np.array([templates[t].n_spheres for t in tid])
    owner = np.repeat(np.arange(n_clumps), counts)
    # contacts between spheres of nearby clumps: sort clumps along x, pair with a close neighbour
    order = np.argsort(pos[:, 0])
    rank = rng.integers(0, n_clumps - 20, n_contacts)
    ca, cb = order[rank], order[rank + rng.integers(1, 20, n_contacts)]
    starts = np.concatenate([[0], np.cumsum(counts)])
    si = starts[ca] + rng.integers(0, counts[ca])
    sj = starts[cb] + rng.integers(0, counts[cb])
    force = rng.lognormal(0.0, 1.0, size=(n_contacts, 3)) * rng.choice([-1, 1], size=(n_contacts, 3))
    point = 0.5 * (pos[ca] + pos[cb])
    sim = SimpleNamespace(s_owner=owner, n_clumps=n_clumps, c_pos=pos, n_spheres=len(owner),
                          active_contacts=lambda: (si, sj, force, point),
                          active_wall_contacts=lambda: (np.zeros(0, np.int64),) * 4)
    return sim, tid, quat, box


class DrainingClient:
    """A websocket client in a thread that reads and counts everything the server sends."""

    def __init__(self, port: int):
        import viser
        self.port, self.version = port, viser.__version__
        self.bytes = 0
        self.messages = 0
        self._stop = False
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()

    async def _run(self):
        import websockets
        async with websockets.connect(f"ws://127.0.0.1:{self.port}", max_size=None,
                                      subprotocols=[f"viser-v{self.version}"]) as ws:
            while not self._stop:
                try:
                    msg = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                self.bytes += len(msg)
                self.messages += 1

    def stop(self):
        self._stop = True
        self.thread.join(3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clumps", type=int, default=7000)
    ap.add_argument("--contacts", type=int, default=100_000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--port", type=int, default=0, help="0: a free port")
    args = ap.parse_args()

    import viser
    from shapes.template import load_library
    from workbench.app import WorkbenchApp
    from workbench.controller import Controller, Frame, clump_contact_counts, force_chains
    from dem.config import preset

    rng = np.random.default_rng(0)
    templates = load_library()
    sim, tid, quat, box = synthetic_bed(args.clumps, args.contacts, templates, rng)
    print(f"synthetic bed: {args.clumps} clumps, {sim.n_spheres} spheres, {args.contacts} contacts, "
          f"{len(templates)} templates")

    # 1. snapshot cost (simulation thread)
    t = []
    for _ in range(5):
        t0 = time.perf_counter()
        contacts = sim.active_contacts()
        a, b, fm = force_chains(sim, 150_000, contacts)
        cc = clump_contact_counts(sim, contacts[0], contacts[1])
        t.append(time.perf_counter() - t0)
    snap_ms = 1e3 * float(np.median(t))
    print(f"snapshot (force chains {len(fm)} clump pairs + contact counts): {snap_ms:.1f} ms median")

    cfg = preset("paper")
    ctl = Controller(cfg, work_dir="/tmp/arrester_bench_frame")  # not started: frames are pushed by hand
    port = args.port or _free_port()
    app = WorkbenchApp(ctl, port=port)
    client = DrainingClient(port)
    time.sleep(1.0)

    def frame(seq: int) -> Frame:
        jiggle = rng.normal(scale=2e-4, size=sim.c_pos.shape)
        p = (sim.c_pos + jiggle).astype(np.float32)
        return Frame(seq=seq, phase="pressing", progress=0.5, paused=False, steps=1000 * seq, time_s=1e-3 * seq,
                     n_contacts=args.contacts, porosity=0.37, steps_per_s=1000.0, error=None, message="bench",
                     settings={}, pending_bed={}, library_version=0, templates=tuple(templates),
                     clump_pos=p, clump_quat=quat.astype(np.float32), clump_template=tid.astype(np.int32),
                     clump_vel=rng.normal(scale=1e-3, size=p.shape).astype(np.float32), clump_contacts=cc,
                     chain_a=a, chain_b=b, chain_force=fm, plate_center=np.array([0.17, 0.12, 0.09]),
                     plate_size=(0.1, 0.1), box_size=tuple(cfg.box_size), n_spheres=sim.n_spheres,
                     record={"displacement_mm": np.linspace(0, 0.01 * seq, seq + 1),
                             "force_N": np.linspace(0, 1.0 * seq, seq + 1)})

    t0 = time.perf_counter()
    app.push(frame(1))  # first frame creates the 50 batched meshes
    first_ms = 1e3 * (time.perf_counter() - t0)
    print(f"first frame (creates meshes for {len(templates)} templates): {first_ms:.0f} ms")

    results = {}
    for label, chains, arrows, colour in (("clumps + force chains (threshold 0.2)", True, False, "clump"),
                                          ("clumps + all force chains (threshold 0)", True, False, "speed"),
                                          ("clumps + chains + velocity arrows", True, True, "speed")):
        app.view.options = dataclasses.replace(app.view.options, show_chains=chains, show_arrows=arrows,
                                               colour_by=colour,
                                               chain_threshold=0.0 if "threshold 0)" in label else 0.2)
        costs, seq, start = [], 2, time.perf_counter()
        b0 = client.bytes
        while time.perf_counter() - start < args.seconds:
            fr = frame(seq)
            t1 = time.perf_counter()
            app.push(fr)
            costs.append(time.perf_counter() - t1)
            seq += 1
        wall = time.perf_counter() - start
        time.sleep(0.5)
        rate = len(costs) / wall
        mb = (client.bytes - b0) / len(costs) / 1e6
        med, p95 = 1e3 * np.median(costs), 1e3 * np.percentile(costs, 95)
        results[label] = {"median_ms": round(float(med), 2), "p95_ms": round(float(p95), 2),
                          "updates_per_s": round(rate, 1), "MB_per_update": round(mb, 2),
                          "chains_shown": app.view.n_chains_shown}
        print(f"{label}: frame update {med:.1f} ms median, {p95:.1f} ms p95; {rate:.1f} updates/s "
              f"(back to back, new frame each time); {mb:.2f} MB received per push (viser drops superseded "
              f"updates for a client that lags); "
              f"{app.view.n_chains_shown} chains shown")
    client.stop()
    app.server.stop()
    ok = all(r["median_ms"] < 20 for r in results.values()) and all(r["updates_per_s"] >= 10 for r in results.values())
    print(json.dumps({"snapshot_ms": round(snap_ms, 2), "first_frame_ms": round(first_ms, 1), **results,
                      "target_met": bool(ok)}))


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


if __name__ == "__main__":
    main()
