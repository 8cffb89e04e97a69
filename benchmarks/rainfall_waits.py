"""Where the rainfall's time goes: at every release check (every 2 ms simulated) each column with a
pebble still waiting is counted as placed, or held by the evenness rule (its pile more than half a
grid spacing above the lowest column), by its last pebble's landing time, or by a pebble in its cell
faster than LANDED_SPEED. Prints the shares and the simulated time per row.

    python benchmarks/rainfall_waits.py [--preset quick] [--seed 1] [--set key=value ...]
"""
import argparse
import sys
import time
from collections import Counter


from dem import procedure
from dem.config import apply_overrides, preset
from dem.procedure import LEVEL_TOLERANCE, CompressionTest


class CountingTest(CompressionTest):
    """A CompressionTest that counts why each waiting column is not placed at each release check."""

    reasons: Counter

    def _release_pending(self) -> None:
        pend = self._pending
        if pend is not None and pend["next"] < len(pend["tid"]):
            heads, heights = self._waiting_heads()
            if heads:
                lowest = min(heights)
                for (col, k), z in zip(heads, heights):
                    if z > lowest + LEVEL_TOLERANCE * self.cfg.grid_spacing:
                        self.reasons["evenness"] += 1
                    elif (self._column_last[col] >= 0
                          and self.sim.time - self._column_placed_at[col] < procedure.LANDING_TIME):
                        self.reasons["landing time"] += 1
                    elif not self._column_ready(col, pend["pos"][k, :2]):
                        self.reasons["cell not calm"] += 1
                    else:
                        self.reasons["placed"] += 1
        super()._release_pending()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    cfg = apply_overrides(preset(a.preset), [f"seed={a.seed}", *a.set]).check()
    t0 = time.perf_counter()
    test = CountingTest(cfg)
    test.reasons = Counter()
    test.start_build()
    columns = len(test._column_last)
    total = test.sim.n_clumps + test.pending_clumps
    while test.phase == "rainfall" and test.advance(5000):
        pass
    rain_time = test.sim.time
    placed_by = test._settle_start  # the rainfall's settling starts when the last pebble is placed
    n = sum(test.reasons.values())
    print(f"{a.preset} seed {a.seed}: {total} pebbles in {columns} columns, the last placed at {placed_by:.3f} s "
          f"simulated ({placed_by / (total / columns) * 1e3:.1f} ms a row), rainfall over at {rain_time:.3f} s, "
          f"{test.sim.steps} steps, "
          f"{time.perf_counter() - t0:.0f} s wall")
    for reason, count in test.reasons.most_common():
        print(f"  {reason:>14}: {count / n:6.1%} of {n} column checks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
