"""dem: a Numba discrete-element engine for rigid multi-sphere clumps with the linear contact model."""
import os as _os

import numba as _numba

# OpenMP launches a parallel region in microseconds (TBB: ~75 us here), which matters at small scenes.
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
# Idle OpenMP threads spin only briefly, then sleep: long spinning made steps 8-17x slower when the
# cores are shared (a UI thread, a sweep's other workers, another program), sleeping at once cost
# ~45 % on a quiet machine. Both are overridable (OMP_WAIT_POLICY, GOMP_SPINCOUNT).
if "OMP_WAIT_POLICY" not in _os.environ:
    _os.environ.setdefault("GOMP_SPINCOUNT", "20000")

from .engine import Material, Simulation  # noqa: E402
from .errors import InputError, SimulationError  # noqa: E402
from .walls import Wall, box_walls, plate_wall  # noqa: E402

__all__ = ["Simulation", "Material", "Wall", "box_walls", "plate_wall", "InputError", "SimulationError"]
