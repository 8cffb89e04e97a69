# Settle a bench scene in YADE for exactly SIM_SECONDS (no early stop) and save sphere positions.
# Usage: BENCH_DIR=../shared/bench yade -j2 -n -x benchmarks/yade_settle_fixed.py SCENE SIM_SECONDS DT OUT
import os
import sys

import numpy as np

sys.path.insert(0, os.environ.get("BENCH_DIR", "."))
from yade_build import build  # noqa: E402

d = build(sys.argv[1], damp_gravity=False)
sim_t, dt, out = float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
O.dt = dt
O.run(int(round(sim_t / dt)), True)
sph = [b for b in O.bodies if isinstance(b.shape, Sphere)]
np.savez(out, box=d["box"], pos=np.array([[*b.state.pos] for b in sph]), radii=d["radii"],
         owner=d["owner"], density=d["density"], contacts=O.interactions.countReal())
print("saved", out, "time", O.time)
