"""The vessel config: every parameter of docs/model.md, and each class of mistake reported clearly."""
import math

import pytest
import yaml

from kbctrl.errors import ConfigError
from kbctrl.model.params import DEFAULT_CONFIG, load_params

from conftest import assert_user_error, run_module

RAW = yaml.safe_load(DEFAULT_CONFIG.read_text())


def test_defaults_match_design(params):
    assert params.l_hull_m == 0.462 and params.w_hull_m == 0.077 and params.h_hull_m == 0.125
    assert params.l_fin_m == 0.300 and params.h_fin_m == 0.070 and params.n_rays == 16
    assert math.degrees(params.theta_rad) == pytest.approx(30.0)
    assert math.degrees(params.theta_end_max_rad) == pytest.approx(45.0)
    assert params.ray_spacing_m == pytest.approx(0.020)
    assert params.h_ref_m == pytest.approx(params.h_fin_m / 2)
    # I_z is the box estimate m (L^2 + W^2) / 12 (docs/model.md).
    assert params.i_z_kg_m2 == pytest.approx(2.6 * (0.462 ** 2 + 0.077 ** 2) / 12, rel=2e-3)


def test_every_entry_states_unit_and_source():
    for key, entry in RAW.items():
        assert "unit" in entry and entry.get("source"), key
    estimates = {k for k, e in RAW.items() if "ESTIMATE" in str(e.get("source", ""))}
    assert {"mass", "i_z", "a_surge", "a_sway", "a_yaw", "l_te", "k_munk"} <= estimates


def test_power_curve_at_configured_wavelength(params):
    f, p = params.power_curve()
    assert f[0] == 0 and p[0] == 0
    assert p[1:].tolist() == [0.256, 0.472, 0.785, 1.229, 1.729, 2.260]  # the 0.15 m row
    half = params.replace(wavelength_m=0.225)
    assert half.power_curve()[1][2] == pytest.approx((0.472 + 0.586) / 2)


def _write(tmp_path, data, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _edit(key, field, value):
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data[key][field] = value
    return data


BAD = {
    "missing key": ({k: v for k, v in RAW.items() if k != "mass"}, ["'mass'", "missing"]),
    "unknown key": ({**RAW, "colour": {"value": 1, "unit": "-"}}, ["'colour'", "unknown"]),
    "wrong type": (_edit("l_fin", "value", "long"), ["'l_fin'", "'long'", "number"]),
    "nan": (_edit("c_t", "value", float("nan")), ["'c_t'", "finite"]),
    "infinity": (_edit("rho", "value", float("inf")), ["'rho'", "finite"]),
    "non-positive length": (_edit("h_fin", "value", 0.0), ["'h_fin'", "positive"]),
    "non-positive mass": (_edit("mass", "value", -2.6), ["'mass'", "positive"]),
    "non-positive coefficient": (_edit("c_d_surge", "value", 0), ["'c_d_surge'", "positive"]),
    "theta_end_max >= 90": (_edit("theta_end_max", "value", 90), ["'theta_end_max'", "(0, 90)"]),
    "theta_end_max <= 0": (_edit("theta_end_max", "value", 0), ["'theta_end_max'", "(0, 90)"]),
    "wrong unit": (_edit("l_hull", "unit", "mm"), ["'l_hull'", "unit must be 'm'"]),
    "fractional rays": (_edit("n_rays", "value", 15.5), ["'n_rays'", "whole number"]),
    "negative munk factor": (_edit("k_munk", "value", -0.1), ["'k_munk'", ">= 0"]),
    "table on a constant-only key": (_edit("c_dc", "table", {"re": [1, 2], "c_d": [1, 1]}),
                                     ["'c_dc'", "unknown key 'table'"]),
    "table unequal lengths": (_edit("c_d_surge", "table", {"re": [2e4, 1e5], "c_d": [0.8]}),
                              ["'c_d_surge' table", "same length"]),
    "table not increasing": (_edit("c_t", "table", {"v_wave_per_l_fin": [1.0, 0.5], "c_t": [0.4, 0.45]}),
                             ["'c_t' table", "strictly increasing"]),
    "table wrong column": (_edit("c_t", "table", {"re": [1.0, 2.0], "c_t": [0.4, 0.45]}),
                           ["'c_t' table", "'v_wave_per_l_fin'"]),
    "table non-positive value": (_edit("c_d_surge", "table", {"re": [2e4, 1e5], "c_d": [0.8, 0.0]}),
                                 ["c_d[1]", "positive"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_config_names_file_key_and_value(tmp_path, case):
    data, fragments = BAD[case]
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_params(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_params(tmp_path / "absent.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("l_hull: {value: 0.462, unit: m\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_params(broken)
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_params(listing)
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing here\n")
    with pytest.raises(ConfigError, match="empty"):
        load_params(empty)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("l_hull: {value: 0.462, unit: m, source: 'Caf\u00e9'}\n".encode("latin-1"))
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_params(latin)
    with pytest.raises(ConfigError, match="is a folder"):
        load_params(tmp_path)


def test_cross_field_check(tmp_path):
    with pytest.raises(ConfigError, match="'l_fin'.*must not exceed 'l_hull'"):
        load_params(_write(tmp_path, _edit("l_fin", "value", 0.5)))


@pytest.mark.parametrize("case", ["nan", "missing key", "theta_end_max >= 90"])
def test_cli_reports_bad_config_with_exit_2(tmp_path, case):
    data, fragments = BAD[case]
    path = _write(tmp_path, data)
    out = tmp_path / "out.json"
    proc = run_module("kbctrl.sim", "--config", str(path), "--json", str(out))
    assert_user_error(proc, str(path), *fragments)
    assert not out.exists()


def test_cli_reports_unreadable_file(tmp_path):
    assert_user_error(run_module("kbctrl.sim", "--config", str(tmp_path / "nope.yaml")), "nope.yaml", "cannot read")
