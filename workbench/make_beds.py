"""Rebuild the embedded beds (workbench/beds/<scene>.npz) with the current engine and settings.

    python -m workbench.make_beds [quick] [tiny]
"""
import sys
import time

from dem.procedure import CompressionTest

from .app import SCENES, default_config


def main(argv=None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(SCENES)
    for name in names:
        cfg = default_config(scene=name)
        t0 = time.perf_counter()
        test = CompressionTest(cfg)
        test.build_bed()
        path = SCENES[name][1]
        test.save_bed(path)
        print(f"{name}: {test.sim.n_clumps} clumps, {test.sim.n_spheres} spheres, porosity "
              f"{test.porosity:.3f}, built in {time.perf_counter() - t0:.0f} s -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
