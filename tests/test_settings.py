"""One description per setting (dem.config.SETTINGS): every surface that takes a setting reads its
default, bounds and unit from it, so they agree. Each setting is walked through --set, a TOML file,
the workbench's sliders and limits, the engine's Material, the command-line flags and a loaded bed."""
from __future__ import annotations

import dataclasses
import math
import re

import pytest

from dem.config import (BED, LIVE, PRESS, SETTINGS, CompressionConfig, apply_overrides, load_config,
                        parse_range, preset, resolve)
from dem.errors import InputError
from workbench.cli import main


def _numeric(s):
    return s.kind in (int, float) and s.bounds is not None


def _outside(s):
    """Values just outside a setting's bounds (each of its sides that has one)."""
    lo, hi = s.bounds
    out = []
    if lo is not None and not s.fallback:
        out.append(lo if s.open[0] else (lo - 1 if s.kind is int else lo - 1e-9 * max(1.0, abs(lo))))
    if hi is not None:
        out.append(hi if s.open[1] else (hi + 1 if s.kind is int else hi + 1e-9 * max(1.0, abs(hi))))
    return out


def _inside(s):
    """Values just inside a setting's bounds."""
    lo, hi = s.bounds
    out = []
    if lo is not None:
        out.append(lo + (1 if s.kind is int else 1e-9) if s.open[0] else lo)
    if hi is not None:
        out.append(hi - (1 if s.kind is int else 1e-9 * max(1.0, abs(hi))) if s.open[1] else hi)
    return out


def _text(s, v):
    if isinstance(s.default, tuple):
        return ",".join([repr(float(v))] * len(s.default))
    return repr(v)


def _example(message: str, name: str) -> str:
    """The 'name=value' a refusal offers as a value that works."""
    m = re.search(rf"\b{name}=(\S+?)[;,)]?(\s|$)", message)
    assert m, message
    return m.group(1)


def test_every_field_is_described_once_and_its_default_is_valid():
    fields = {f.name: f for f in dataclasses.fields(CompressionConfig)}
    assert list(SETTINGS) == list(fields)
    cfg = CompressionConfig()
    for name, s in SETTINGS.items():
        assert s.applies in (LIVE, PRESS, BED) and s.help and isinstance(s.unit, str)
        assert getattr(cfg, name) == s.default
        s.check(s.default)
        if s.fallback:
            assert s.fallback in SETTINGS and s.within(-1.0)
        if s.slider is not None:
            lo, hi, step = s.slider
            assert s.within(lo) and s.within(hi) and 0 < step < hi - lo
    for p in ("paper", "quick", "tiny", "tiny_poured"):
        preset(p).check()


def _fit_the_others(name, v, base):
    """--set items for the settings that the checks between settings tie to `name` (the layer below
    the box's height, the press depth below the layer, the plate inside the box), chosen to hold
    with name = v, so that a value just inside name's own bounds meets those bounds alone."""
    bx, by, bz = base.box_size
    if name == "layer_thickness":
        return [f"press_depth={v / 2!r}", f"box_size={bx!r},{by!r},{max(bz, 2 * v)!r}"]
    if name == "box_size":
        return [f"layer_thickness={v / 2!r}", f"press_depth={v / 4!r}", f"plate_size={v!r},{v!r}"]
    return []


@pytest.mark.parametrize("name", [n for n, s in SETTINGS.items() if _numeric(s)])
def test_set_and_toml_refuse_a_value_just_outside_the_bounds_and_take_one_just_inside(name, tmp_path):
    s = SETTINGS[name]
    base = preset("paper")
    for v in _outside(s):
        with pytest.raises(InputError, match=rf"\b{name}\b") as err:
            resolve("paper", None, [f"{name}={_text(s, v)}"])
        # refused by its own bounds, not by a check between settings
        assert s.bounds_text() in str(err.value)
        # the value the message offers works
        ok = _example(str(err.value), name)
        assert apply_overrides(base, [f"{name}={ok}"]).check()
        toml = tmp_path / "c.toml"
        value = f"[{_text(s, v)}]" if isinstance(s.default, tuple) else _text(s, v)
        toml.write_text(f'preset = "paper"\n{name} = {value}\n')
        with pytest.raises(InputError, match=rf"\b{name}\b"):
            load_config(toml).check()
    for v in _inside(s):
        c = apply_overrides(base, [f"{name}={_text(s, v)}", *_fit_the_others(name, v, base)])
        assert c.check() == c


def test_the_workbench_limits_and_sliders_are_the_settings(tmp_path):
    from workbench.app import WorkbenchApp, default_config
    from workbench.controller import LIVE_SETTINGS, WORKBENCH_SETTINGS, Controller

    assert LIVE_SETTINGS == tuple(n for n, s in SETTINGS.items() if s.applies == LIVE)
    ctl = Controller(default_config(scene="tiny"), work_dir=tmp_path)  # not started: commands queue up
    for name in WORKBENCH_SETTINGS:
        s = SETTINGS[name]
        for v in _outside(s):
            with pytest.raises(InputError, match=rf"\b{name}\b"):
                ctl.set_setting(name, v)
        for v in _inside(s):
            ctl.set_setting(name, v)
            assert ctl._commands.get_nowait() == ("set", (name, v))
    with pytest.raises(InputError, match="unknown setting"):
        ctl.set_setting("density", 2000.0)

    made = {}

    class Gui:
        def add_slider(self, label, lo, hi, step, initial, hint=""):
            made[label] = (lo, hi, step, initial, hint)
            return label

    class Fake:
        server = type("S", (), {"gui": Gui()})()

    cfg = default_config(scene="tiny")
    for name in WORKBENCH_SETTINGS:
        s = SETTINGS[name]
        made.clear()
        WorkbenchApp._slider(Fake(), name, name, cfg)
        (label, (lo, hi, step, initial, hint)), = made.items()
        unit, factor = s.shown
        assert (unit in label) if unit else label == name
        to_si = lambda x: WorkbenchApp.slider_value(name, x)
        assert s.within(to_si(lo)) and s.within(to_si(hi)), name
        assert to_si(lo) == pytest.approx(s.slider[0]) and to_si(hi) == pytest.approx(s.slider[1])
        assert to_si(step) == pytest.approx(s.slider[2])
        # the shown value is rounded to a tenth of the step's leading digit: within 0.05 steps
        assert abs(to_si(initial) - getattr(cfg, name)) <= 0.05 * s.slider[2]
        assert s.help in hint
    # a value a hair below damping's open top: the slider's rounding stays inside the bounds
    made.clear()
    WorkbenchApp._slider(Fake(), "damping", "d", dataclasses.replace(cfg, damping=0.99996))
    lo, hi, _, initial, _ = next(iter(made.values()))
    assert SETTINGS["damping"].within(hi) and lo <= initial <= hi
    # the layer slider stops 5 mm below the box's top
    made.clear()
    WorkbenchApp._slider(Fake(), "layer_thickness", "t", cfg, hi=cfg.box_size[2] - 5e-3)
    assert WorkbenchApp.slider_value("layer_thickness", next(iter(made.values()))[1]) == pytest.approx(0.045)


def test_material_defaults_and_checks_are_the_settings():
    from dem.engine import Material

    m = Material()
    assert (m.kn, m.ks, m.friction) == tuple(SETTINGS[n].default for n in ("kn", "ks", "friction"))
    for name in ("kn", "ks", "friction"):
        s = SETTINGS[name]
        for v in _outside(s):
            with pytest.raises(InputError, match=rf"\b{name}\b"):
                Material(**{name: v}).check()
        for v in _inside(s):
            Material(**{name: v}).check()


def test_the_simulate_flags_are_the_settings(tmp_path, capsys):
    from workbench.cli import build_parser

    args = build_parser().parse_args(["simulate", "s.npz", "--time", "1", "--out", "f.npz"])
    for name in ("kn", "ks", "friction", "damping"):
        assert getattr(args, name) == SETTINGS[name].default
    for name in ("kn", "ks", "friction", "damping"):
        for v in _outside(SETTINGS[name]):
            rc = main(["simulate", str(tmp_path / "missing.npz"), "--time", "0.1", f"--{name}={v!r}",
                       "--out", str(tmp_path / "f.npz")])
            err = capsys.readouterr().err
            assert rc == 2 and f"--{name}" in err and "Traceback" not in err, err


def test_one_range_parser_and_one_meaning_of_a_single_friction():
    import argparse

    from workbench.discover_commands import discovery_settings, register, settings_from_args
    from workbench.discover_panel import parse_friction_range

    assert parse_range("0.2:0.6", "--range", setting="friction") == (0.2, 0.6)
    for bad in ("0.6:0.2", "0.4", "0.4:0.4", "abc", "0.1:0.2:0.3", "nan:1"):
        with pytest.raises(InputError):
            parse_range(bad, "--range", setting="friction")
    # the bounds are the setting's: friction 0 to 2
    with pytest.raises(InputError, match="friction"):
        parse_range("0.2:2.5", "--range", setting="friction")
    assert parse_range("0:2", "--range", setting="friction") == (0.0, 2.0)
    # one value is a friction measured on its own, kept fixed: the tab takes it, the command line
    # points to --friction, which gives the same settings
    assert parse_friction_range("0.4") == parse_friction_range("0.4:0.4") == (0.4, 0.4)
    with pytest.raises(InputError, match="--friction 0.4"):
        parse_range("0.4", "--friction-range", setting="friction", fixed_as="--friction")
    with pytest.raises(InputError, match="friction"):
        parse_friction_range("0.2:2.5")
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    base = ["discover", "--measured", "m.csv", "--preset", "tiny", "--out", "o"]
    cli = settings_from_args(ap.parse_args(base + ["--friction", "0.4"]))
    tab = discovery_settings("tiny", False, friction_range=parse_friction_range("0.4"))
    assert cli == tab and cli.fixed_friction
    cli = settings_from_args(ap.parse_args(base + ["--friction-range", "0.25:0.55", "--noise-seeds", "3"]))
    assert cli == discovery_settings("tiny", False, friction_range=(0.25, 0.55), noise_seeds=3)
    for fixed in ("-0.1", "2.5"):
        with pytest.raises(InputError, match=f"--friction {fixed}"):
            settings_from_args(ap.parse_args(base + ["--friction", fixed]))


def test_measured_speeds_and_conditions_follow_the_setting_bounds(tmp_path):
    from dem.studies import read_measured
    from workbench.discover_commands import parse_conditions

    hi = SETTINGS["plate_velocity"].bounds[1]
    assert parse_conditions(f"{0.99 * hi}:0.06:0.002") == [(0.99 * hi, 0.06, 0.002)]
    with pytest.raises(InputError, match="plate speed"):
        parse_conditions(f"{hi}:0.06:0.002")
    rows = "".join(f"A,{{v}},0.06,{0.1 * k},{10.0 * k}\n" for k in range(1, 7))
    p = tmp_path / "m.csv"
    head = "test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N\n"
    p.write_text(head + rows.format(v=0.99 * hi))
    assert read_measured(p, long_form=True)["A"]["plate_velocity_m_s"] == pytest.approx(0.99 * hi)
    p.write_text(head + rows.format(v=hi))
    with pytest.raises(InputError, match="plate_velocity_m_s"):
        read_measured(p, long_form=True)


# ----- a loaded bed -------------------------------------------------------------------------
def _tiny_bed():
    from workbench.app import SCENES, default_config
    bed = SCENES["tiny"][1]
    if not bed.exists():
        pytest.skip("embedded tiny bed missing")
    return default_config(scene="tiny"), bed


def _another(name, cfg, tmp_path):
    """Another valid value of a setting for the tiny scene."""
    v = getattr(cfg, name)
    special = {"library": str(tmp_path), "box_size": (0.06, 0.06, 0.051), "plate_size": (0.027, 0.027),
               "wall_friction": 0.3, "rain_damping": 0.5, "seating_force": 1.0, "max_clumps": 17,
               "laying_effects": True, "effects": {"rolling_resistance": 0.1}}
    if name in special:
        return special[name]
    if isinstance(v, int):
        return v + 1
    return 0.9 * v if v else 0.1


@pytest.mark.parametrize("name", list(SETTINGS))
def test_a_loaded_bed_takes_every_press_setting_and_refuses_every_bed_setting(name, tmp_path):
    from dem.procedure import CompressionTest

    cfg, bed = _tiny_bed()
    new = _another(name, cfg, tmp_path)
    changed = dataclasses.replace(cfg, **{name: new})
    if name == "laying_effects":  # laid with effects: only then does laying_effects change the bed
        changed = dataclasses.replace(changed, effects={"rolling_resistance": 0.1})
    changed.check()
    if SETTINGS[name].applies == BED:
        with pytest.raises(InputError, match=rf"\b{name}\b"):
            CompressionTest.from_bed(changed, bed)
    else:
        test = CompressionTest.from_bed(changed, bed)
        assert getattr(test.cfg, name) == new


def test_a_loaded_bed_is_a_whole_test(tmp_path):
    """from_bed builds its test through the constructor: every attribute a new test has, a loaded
    one has, and saving it again gives the same bed."""
    from dem.procedure import CompressionTest

    cfg, bed = _tiny_bed()
    loaded = CompressionTest.from_bed(cfg, bed)
    fresh = CompressionTest(cfg, templates=loaded.templates)
    assert set(vars(fresh)) <= set(vars(loaded))
    assert loaded.phase == "ready" and loaded.settle_reached and loaded.mass_scale == cfg.press_mass_scale
    loaded.save_bed(tmp_path / "again.npz")
    again = CompressionTest.from_bed(cfg, tmp_path / "again.npz")
    assert (again.porosity, again.bed_height, again.settle_reached, again.sim.dt) == \
        (loaded.porosity, loaded.bed_height, loaded.settle_reached, loaded.sim.dt)


def test_dt_safety_and_stiffness_on_a_loaded_bed_set_a_fresh_press_step():
    from dem.engine import Simulation
    from dem.procedure import CompressionTest

    cfg, bed = _tiny_bed()
    saved = Simulation.load(bed)
    same = CompressionTest.from_bed(cfg, bed)
    # the bed's own settings give the bed's own step: the same product of the same numbers
    assert same.sim.dt == saved.dt
    finer = CompressionTest.from_bed(dataclasses.replace(cfg, dt_safety=0.25), bed)
    assert finer.sim.dt == pytest.approx(0.25 * saved.dt_critical, rel=1e-12)
    assert finer.sim.dt < same.sim.dt
    # a stiffer contact shortens the critical step; the step follows it instead of being refused
    stiff = CompressionTest.from_bed(dataclasses.replace(cfg, kn=4 * cfg.kn, ks=4 * cfg.ks), bed)
    assert stiff.sim.dt_critical < saved.dt_critical
    assert stiff.sim.dt == pytest.approx(cfg.dt_safety * stiff.sim.dt_critical, rel=1e-12)


def _scene_args():
    from workbench.app import SCENES
    return [a for o in SCENES["tiny"][0] for a in ("--set", o)]


def test_compress_on_a_bed_applies_dt_safety(tmp_path):
    import json

    from dem.engine import Simulation

    _, bed = _tiny_bed()
    critical = Simulation.load(bed).dt_critical
    rc = main(["compress", "--preset", "quick", *_scene_args(), "--set", "dt_safety=0.25",
               "--set", "press_depth=0.0002", "--bed", str(bed), "--out", str(tmp_path / "o")])
    assert rc == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["dt_safety"] == 0.25
    assert summary["time_step_s"] == pytest.approx(0.25 * critical, rel=1e-12)


def test_compress_on_a_bed_refuses_a_bed_setting_with_the_reason(tmp_path, capsys):
    _, bed = _tiny_bed()
    rc = main(["compress", "--preset", "quick", *_scene_args(), "--set", "rain_friction=0.3", "--bed", str(bed),
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "rain_friction" in err and "0.1" in err and "--bed" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_every_bed_setting_is_in_a_beds_cache_key():
    """A study reuses a cached bed by its key: a BED setting left out of the key would press a bed
    laid with another value."""
    from dem.studies import bed_key

    base = preset("tiny")
    for name in (n for n, s in SETTINGS.items() if s.applies == BED):
        if name == "library":
            continue  # a folder that must exist; its key entry is the path string, as every other
        other = _another(name, base, None)
        changed = dataclasses.replace(base, **{name: other})
        if name == "laying_effects":
            base_fx = dataclasses.replace(base, effects={"rolling_resistance": 0.1})
            assert bed_key(dataclasses.replace(base_fx, laying_effects=True)) != bed_key(base_fx), name
            continue
        assert bed_key(changed) != bed_key(base), name


def test_the_settings_reference_is_written_from_the_settings(capsys):
    """docs/settings.md is what `arrester settings` prints: a row per setting with its default and
    valid values, so the reference cannot drift from dem.config.SETTINGS."""
    from pathlib import Path

    assert main(["settings"]) == 0
    printed = capsys.readouterr().out
    doc = Path(__file__).resolve().parents[1] / "docs" / "settings.md"
    assert doc.read_text() == printed, "docs/settings.md is stale: arrester settings > docs/settings.md"
    rows = {line.split("|")[1].strip(" `"): line for line in printed.splitlines() if line.startswith("| `")}
    from dem.effects import EFFECTS
    assert list(rows) == list(SETTINGS) + [f"effects.{name}" for name in EFFECTS]
    for name, s in SETTINGS.items():
        cells = [c.strip() for c in rows[name].split("|")[1:-1]]
        assert cells[4] == s.applies
        if _numeric(s):
            assert cells[3] == s.bounds_text(with_unit=False) and cells[2] == (s.unit or "-")


def test_a_study_shares_a_bed_across_press_settings_and_lays_one_per_bed_setting():
    """run_presses lays the bed of bed_config(run, settle_with): runs that differ in friction or
    damping share it, runs that differ in rain_friction or rain_damping (bed settings) get their
    own, which from_bed then takes without a refusal."""
    from dem.config import bed_mismatches
    from dem.studies import bed_config, bed_key

    base = preset("tiny")
    key = lambda **kw: bed_key(bed_config(dataclasses.replace(base, **kw), settle_with=base))
    assert key(friction=0.6) == key(damping=0.5) == key(wall_friction=0.3) == bed_key(base)
    assert key(rain_friction=0.3) != bed_key(base) and key(rain_damping=0.2) != bed_key(base)
    for run in (dataclasses.replace(base, rain_friction=0.3), dataclasses.replace(base, friction=0.6),
                dataclasses.replace(base, rain_friction=-1.0, friction=0.6)):
        laid = bed_config(run, settle_with=base).to_dict()
        assert bed_mismatches(run, laid) == []
