"""dem: a Numba discrete-element engine for rigid multi-sphere clumps with the linear contact model."""
import os as _os

import numba as _numba

# OpenMP launches a parallel region in microseconds (TBB: ~75 us here), which matters at small scenes.
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
# Idle OpenMP threads sleep instead of spinning: when the cores are shared (a UI thread, a sweep's
# other workers, another program) spinning barriers made steps 8-17x slower here; alone it costs
# little. Set OMP_WAIT_POLICY=ACTIVE to spin.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .engine import Material, Simulation  # noqa: E402
from .errors import InputError, SimulationError  # noqa: E402
from .walls import Wall, box_walls, plate_wall  # noqa: E402

__all__ = ["Simulation", "Material", "Wall", "box_walls", "plate_wall", "InputError", "SimulationError"]
