"""Compression-test settings: TOML, overrides, and clear errors before any simulation starts."""
import pytest

from dem.config import CompressionConfig, apply_overrides, load_config, preset, resolve
from dem.errors import InputError
from workbench.cli import main


def test_paper_defaults_and_short_keys():
    cfg = preset("paper")
    assert cfg.box_size == (0.343, 0.236, 0.1635) and cfg.plate_size == (0.1, 0.1)
    assert cfg.layer_thickness == 0.0885 and cfg.density == 2777.0 and cfg.friction == 0.4
    assert cfg.plate_velocity == pytest.approx(0.2 / 60)
    assert cfg.press_depth == 0.0042
    c = apply_overrides(cfg, ["seed=3", "friction=0.25", "damping=0.5", "plate_velocity=0.005",
                              "layer_thickness=0.05", "n_main=5", "press_depth=0.003"]).check()
    assert (c.seed, c.friction, c.damping, c.plate_velocity, c.layer_thickness, c.n_main, c.press_depth) == \
        (3, 0.25, 0.5, 0.005, 0.05, 5, 0.003)


def test_toml_round_trip(tmp_path):
    cfg = apply_overrides(preset("quick"), ["friction=0.3"])
    p = tmp_path / "c.toml"
    p.write_text(cfg.to_toml())
    assert load_config(p) == cfg
    laid = apply_overrides(cfg, ["laying_effects=true", "effects.rolling_resistance=0.5"])
    p.write_text(laid.to_toml())
    assert load_config(p) == laid and laid.laying_effects is True
    assert apply_overrides(laid, ["laying_effects=no"]).laying_effects is False
    p.write_text('preset = "quick"\nfriction = 0.55\n')
    c = load_config(p)
    assert c.friction == 0.55 and c.box_size == preset("quick").box_size


@pytest.mark.parametrize("item, words", [
    ("frictoin=0.3", "unknown setting 'frictoin'"),
    ("friction=nan", "friction"),
    ("friction=-0.1", "friction"),
    ("layer_thickness=0.2", "layer_thickness"),
    ("layer_thickness=0.3", "not below the box height 0.08 m: choose a thinner layer or a taller box, e.g. "
                            "--set box_size=0.12,0.1,0.48"),
    ("plate_size=0.5,0.1", "plate_size"),
    ("plate_velocity=0", "plate_velocity"),
    ("n_main=2.5", "n_main"),
    ("library=/no/such/folder", "library"),
    ("effects.warp_drive=1", "effects.warp_drive"),
    ("laying_effects=maybe", "laying_effects = 'maybe' is not a valid bool"),
])
def test_bad_settings_are_named(item, words):
    with pytest.raises(InputError, match=words.replace("(", r"\(").replace(".", r"\.")):
        resolve("quick", None, [item])


def test_unknown_toml_key_is_an_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("friction = 0.3\nplate_speed = 0.01\n")
    with pytest.raises(InputError, match="unknown setting 'plate_speed'"):
        load_config(p)


def test_cli_bad_input_exits_2_without_traceback(tmp_path, capsys):
    rc = main(["compress", "--preset", "quick", "--set", "layer_thickness=0.5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "layer_thickness" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()
    rc = main(["compress", "--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "not found" in capsys.readouterr().err
    # a sweep's bad value names the option it came from
    rc = main(["sweep", "--preset", "tiny", "--vary", "friction=0.2,abc", "--out", str(tmp_path / "s")])
    assert rc == 2 and "error: --vary: setting friction = 'abc' is not a valid float" in capsys.readouterr().err


def test_reproduce_reports_the_mean_and_spread_over_packing_seeds(tmp_path, monkeypatch):
    """The report's arithmetic over several seeds, on known straight-line curves (no simulation):
    F = slope x d with slope = 100 x value + seed, so the mean and sd over seeds are known."""
    import itertools

    import numpy as np

    import dem.reproduce as R
    from dem.config import preset

    def fake_sweep(cfg, vary, out, log=None, beds_dir=None):
        rows = []
        keys = list(vary)
        for combo in itertools.product(*(vary[k] for k in keys)):
            values = dict(zip(keys, combo))
            name = "_".join(f"{k}-{v}" for k, v in values.items())
            slope = 100 * float(values[keys[0]]) + int(values.get("seed", cfg.seed))
            d = np.linspace(0, 4.5, 46)
            (out / name).mkdir(parents=True, exist_ok=True)
            (out / name / "force_displacement.csv").write_text(
                "displacement_mm,force_N\n" + "".join(f"{a},{slope * a}\n" for a in d))
            rows.append({**values, "run": name, "porosity": 0.4})
        return rows

    monkeypatch.setattr(R, "run_sweep", fake_sweep)
    res = R.reproduce(preset("quick"), "quick", tmp_path, log=lambda m: None, seeds=[1, 3])
    # friction 0.2: slopes 21 and 23 -> F(4.2 mm) 88.2 and 96.6, mean 92.4, sd 5.94
    assert res["friction_F4p2"][0] == pytest.approx(92.4)
    text = (tmp_path / "report.md").read_text()
    assert "92.40 ± 5.94" in text and "packing seeds 1, 3" in text
    single = R.reproduce(preset("quick"), "quick", tmp_path / "one", log=lambda m: None, seeds=[3])
    assert single["friction_F4p2"][0] == pytest.approx(23 * 4.2)


def test_reproduce_refuses_bad_seeds(tmp_path, capsys):
    rc = main(["reproduce", "--preset", "quick", "--seeds", "1,x", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "--seeds '1,x'" in err and "Traceback" not in err
    assert not (tmp_path / "r" / "report.md").exists()
