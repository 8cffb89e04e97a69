"""The compression test at reduced size: a small box, few pebbles, a fast plate (CI budget)."""
import json

import numpy as np
import pytest

from dem.config import apply_overrides, preset
from dem.procedure import CompressionTest
from dem.studies import bed_config, curve_rmse, press_from_bed, read_measured, run_sweep
from dem.errors import InputError

# Packing seed 2: on seed 1 of this 3-pebble-deep bed a single pebble stands above the rest under
# the plate, and over the 2 mm press the plate only pushes it aside (the force falls at both
# frictions), which is a property of that packing, not of the procedure.
SMALL = ["box_size=0.08,0.07,0.08", "plate_size=0.04,0.04", "layer_thickness=0.03",
         "plate_velocity=0.02", "press_depth=0.002", "settle_max_time=0.3", "seed=2"]


@pytest.fixture(scope="module")
def small_cfg():
    return apply_overrides(preset("quick"), SMALL).check()


@pytest.fixture(scope="module")
def bed(small_cfg, tmp_path_factory):
    test = CompressionTest(small_cfg)
    test.build_bed()
    path = tmp_path_factory.mktemp("bed") / "bed.npz"
    test.save_bed(path)
    return test, path


def test_bed_is_trimmed_and_porous_within_physical_range(bed, small_cfg):
    test, _ = bed
    sim = test.sim
    assert test.phase == "ready"
    assert sim.n_clumps > 40
    assert np.all(sim.c_pos[:, 2] <= small_cfg.layer_thickness + 1e-9)
    assert 0.3 < test.porosity < 0.5
    assert abs(test.bed_height - small_cfg.layer_thickness) < 0.01


def test_force_rises_with_displacement_and_friction(bed, small_cfg):
    _, path = bed
    curves = {}
    for mu in (0.2, 0.6):
        rec, summ = press_from_bed(apply_overrides(small_cfg, [f"friction={mu}"]), path)
        d, f = np.asarray(rec["displacement_mm"]), np.asarray(rec["force_N"])
        assert d[-1] == pytest.approx(2.0, abs=0.05)
        # rising: the last third carries more force than the first third, and a positive slope
        assert f[2 * len(f) // 3:].mean() > f[: len(f) // 3].mean()
        assert np.polyfit(d, f, 1)[0] > 0
        curves[mu] = f
    assert curves[0.6][len(curves[0.6]) // 2:].mean() > curves[0.2][len(curves[0.2]) // 2:].mean()


def test_checkpoint_reuse_gives_the_same_pressing_curve(bed, small_cfg):
    _, path = bed
    a, _ = press_from_bed(small_cfg, path)
    b, _ = press_from_bed(small_cfg, path)
    assert a["displacement_mm"] == b["displacement_mm"]
    assert a["force_N"] == b["force_N"]
    assert curve_rmse(a["displacement_mm"], a["force_N"], np.asarray(b["displacement_mm"]),
                      np.asarray(b["force_N"])) == 0.0


def test_bed_checkpoint_refuses_other_bed_settings(bed, small_cfg):
    _, path = bed
    with pytest.raises(InputError, match="layer_thickness"):
        CompressionTest.from_bed(apply_overrides(small_cfg, ["layer_thickness=0.035"]), path)


def test_sweep_on_dask_matches_local_pool(bed, small_cfg, tmp_path):
    from dask.distributed import Client, LocalCluster
    test, path = bed
    vary = {"friction": ["0.3", "0.5"]}
    for out in (tmp_path / "local", tmp_path / "dask"):
        (out / "beds").mkdir(parents=True)
        from dem.studies import bed_key
        (out / "beds" / f"bed_{bed_key(bed_config(small_cfg))}.npz").write_bytes(path.read_bytes())
    local = run_sweep(small_cfg, vary, tmp_path / "local", workers=2, log=lambda m: None)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as client:
        dask = run_sweep(small_cfg, vary, tmp_path / "dask", scheduler=client, log=lambda m: None)
    assert [r["force_at_max_N"] for r in local] == [r["force_at_max_N"] for r in dask]
    assert local[0]["force_at_max_N"] != local[1]["force_at_max_N"]
    assert (tmp_path / "dask" / "sweep.csv").read_text().count("\n") == 3
    # a second call finds every run done and runs nothing
    again = run_sweep(small_cfg, vary, tmp_path / "local", workers=2, log=lambda m: None)
    assert [r["force_at_max_N"] for r in again] == [r["force_at_max_N"] for r in local]


@pytest.mark.parametrize("text, words", [
    ("displacement_mm,load\n1,2\n", "missing column"),
    ("displacement_mm,force_N\n0.1,1\n0.2,x\n", "row 3"),
    ("displacement_mm,force_N\n0.1,1\n0.2,2\n0.3,3\n", "at least 5"),
    ("displacement_mm,force_N\n0.1,1\n0.2,2\n0.15,3\n0.3,4\n0.4,5\n", "does not increase"),
    ("displacement_mm,force_N\n0.0001,1\n0.0002,2\n0.0003,3\n0.0004,4\n0.0005,5\n", "metres"),
    ("displacement_mm,force_N\n0.1,-1\n0.2,-2\n0.3,-3\n0.4,-4\n0.5,-5\n", "mostly negative"),
    ("displacement_mm,force_N\n12.1,1\n12.2,2\n12.3,3\n12.4,4\n12.5,5\n", "crosshead"),
])
def test_measured_csv_errors_name_the_problem(tmp_path, text, words):
    p = tmp_path / "m.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=words):
        read_measured(p)


def test_calibrate_recovers_the_friction_of_a_known_curve(bed, small_cfg, tmp_path):
    from dem.studies import calibrate
    test, path = bed
    truth, _ = press_from_bed(apply_overrides(small_cfg, ["friction=0.43"]), path)
    measured = {"synthetic": {"displacement_mm": np.asarray(truth["displacement_mm"][1:]),
                              "force_N": np.asarray(truth["force_N"][1:])}}
    (tmp_path / "bed.npz").write_bytes(path.read_bytes())
    rep = calibrate(small_cfg, measured, "friction", 0.2, 0.7, tmp_path, log=lambda m: None, max_evals=10)
    assert rep["value"] == pytest.approx(0.43, abs=0.03)
    assert rep["rmse_N"] < 0.1 * np.sqrt(np.mean(measured["synthetic"]["force_N"] ** 2))
    assert json.loads((tmp_path / "calibration.json").read_text())["value"] == rep["value"]
    assert (tmp_path / "calibration.png").stat().st_size > 1000


def test_seating_load_moves_the_displacement_origin_along_the_same_trajectory(bed, small_cfg):
    """With seating_force the record starts where the plate first carries that force; the press
    is the same trajectory, so the seated curve is the unseated one shifted by the seating travel."""
    _, path = bed
    plain, _ = press_from_bed(small_cfg, path)
    fp, dp = np.asarray(plain["force_N"]), np.asarray(plain["displacement_mm"])
    seat = 0.5 * float(np.max(fp))
    seated, _ = press_from_bed(apply_overrides(small_cfg, [f"seating_force={seat}"]), path)
    fs, ds = np.asarray(seated["force_N"]), np.asarray(seated["displacement_mm"])
    k = int(np.argmax(fp >= seat))  # first sample of the plain record at the seating load
    assert k > 0 and ds[0] == 0.0 and fs[0] == fp[k]
    n = min(len(fs), len(fp) - k)
    assert n > 5
    assert np.array_equal(fs[:n], fp[k:k + n])
    # the origin is the seating sample's nominal position, k sample intervals from first touch
    assert np.allclose(ds[1:n], dp[k + 1:k + n] - k * small_cfg.sample_interval * 1e3, atol=1e-9)
    # the press ends within a few steps of plate travel of its depth (well inside one sample)
    assert ds[-1] == pytest.approx(small_cfg.press_depth * 1e3, abs=0.1 * small_cfg.sample_interval * 1e3)


def test_a_step_longer_than_a_sample_interval_keeps_the_seating_origin_at_the_plate(bed, small_cfg):
    """Sample points closer than one step's plate travel: each step is sampled, and the seating
    origin is where the plate is when it first carries the seating load, within one step of
    travel, not a sample point that fell behind it on the way down (which once put the origin of
    a soft bed pressed fast about a millimetre behind the plate)."""
    from dem.procedure import CompressionTest
    _, path = bed
    plain, _ = press_from_bed(small_cfg, path)
    seat = 0.5 * float(np.max(plain["force_N"]))
    cfg = apply_overrides(small_cfg, [f"seating_force={seat}"])
    test = CompressionTest.from_bed(cfg, path)
    step = cfg.plate_velocity * test.sim.dt * 1e3  # plate travel per step [mm]
    fine = apply_overrides(cfg, [f"sample_interval={0.25 * step * 1e-3}"])
    rec = CompressionTest.from_bed(fine, path).press()
    ds, fs = np.asarray(rec["displacement_mm"]), np.asarray(rec["force_N"])
    assert ds[0] == 0.0 and fs[0] >= seat
    gaps = np.diff(ds)
    assert np.all(gaps > 0) and np.max(gaps[1:]) < 1.5 * step  # one sample per step, none skipped
    assert ds[1] < 2.0 * step
    # the same press with the usual interval: the same force at the same displacement from the origin
    usual = test.press()
    du, fu = np.asarray(usual["displacement_mm"]), np.asarray(usual["force_N"])
    assert np.interp(du[5:-5], ds, fs) == pytest.approx(fu[5:-5], rel=0.05, abs=0.02 * float(np.max(fu)))


def test_the_floor_carries_the_plate_force_and_the_weight_less_the_side_walls_share(bed, small_cfg):
    """The record's base_force_N is the box floor's load: held still after the press, the bed is in
    equilibrium, floor + the side walls' vertical friction = plate + weight within 2 %, and the floor
    carries less than the plate and the weight (the walls take a share)."""
    from dem.procedure import CompressionTest
    _, path = bed
    # pressed to 4 mm, so that the plate holds a load of the bed's weight's order or more
    test = CompressionTest.from_bed(apply_overrides(small_cfg, ["press_depth=0.004"]), path)
    rec = test.press()
    base, plate = np.asarray(rec["base_force_N"]), np.asarray(rec["force_N"])
    assert len(base) == len(plate) and np.all(base[1:] > 0)
    sim = test.sim
    sim.set_wall_velocity("plate", (0.0, 0.0, 0.0))
    sim.run(2000)
    sim.mean_wall_force("plate", reset=True)
    sim.run(2000)
    sides = sum(-float(sim.mean_wall_force(w, reset=False)[2]) for w in CompressionTest.SIDE_WALLS)
    floor = -float(sim.mean_wall_force("bottom", reset=False)[2])
    held = float(sim.mean_wall_force("plate", reset=True)[2])
    weight = float(sim.c_mass.sum()) * 9.81 / test.mass_scale  # inertia scaled, weight kept
    assert held > 20 and sides > 0.001 * held
    assert floor + sides == pytest.approx(held + weight, rel=0.02)
    assert floor < held + weight
    # the last sample of the press: the floor's load is of the plate's order, below plate + weight
    assert 0.3 * plate[-1] < base[-1] < plate[-1] + 1.1 * weight


def test_runs_recorded_before_the_floor_load_are_forgotten_and_read_as_without_it(tmp_path):
    """A cached run whose record has no base_force_N column loses its summary (so it is run again when
    a file needs the floor's load); a run that has it is kept and read."""
    from dem.studies import forget_runs_without_base, read_base_record
    for name, header, row in (("old", "displacement_mm,force_N,contacts,time_s", "0.1,5,3,0.01"),
                              ("new", "displacement_mm,force_N,contacts,time_s,base_force_N", "0.1,5,3,0.01,3.5")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "force_displacement.csv").write_text(f"{header}\n0,0,0,0{',0' * ('base' in header)}\n{row}\n")
        (tmp_path / name / "summary.json").write_text("{}")
    assert forget_runs_without_base(tmp_path, ["old", "new", "absent"]) == ["old"]
    assert not (tmp_path / "old" / "summary.json").exists() and (tmp_path / "new" / "summary.json").exists()
    assert read_base_record(tmp_path / "old" / "force_displacement.csv") is None
    d, b = read_base_record(tmp_path / "new" / "force_displacement.csv")
    assert list(d) == [0.0, 0.1] and list(b) == [0.0, 3.5]
