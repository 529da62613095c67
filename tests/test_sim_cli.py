"""``python -m kbctrl.sim``: its JSON keys, files and its refusals."""
import json
import math

import pytest

from conftest import assert_user_error, run_module
from kbctrl.fin import alpha_from_theta_end


def test_turn_json_and_files(tmp_path, params):
    out = tmp_path / "turn.json"
    proc = run_module("kbctrl.sim", "--f", "2", "--turn-at", "10", "--xbr-frac", "0.2", "--theta-end", "40",
                      "--t-end", "60", "--json", str(out), "--csv", str(tmp_path / "turn.csv"),
                      "--plot", str(tmp_path / "plots"))
    assert proc.returncode == 0, proc.stderr
    assert "turning radius" in proc.stdout
    data = json.loads(out.read_text())
    assert set(data["final"]) == {"x", "y", "psi", "u", "v", "r"}
    assert set(data["steady"]) == {"u", "v", "r"}
    alpha = float(alpha_from_theta_end(math.radians(40), 0.2 * params.l_fin_m, params))
    assert data["alpha_rad"] == pytest.approx(alpha)
    # 50 s after the turn began the vessel has settled onto the steady turn
    assert data["final"]["r"] == pytest.approx(data["steady"]["r"], rel=1e-3)
    r = data["steady"]
    assert data["turn_radius_m"] == pytest.approx(math.hypot(r["u"], r["v"]) / abs(r["r"]))
    assert (tmp_path / "turn.csv").stat().st_size > 0
    assert (tmp_path / "plots" / "timeseries.png").exists() and (tmp_path / "plots" / "path.png").exists()


def test_straight_run_has_no_radius(tmp_path):
    out = tmp_path / "straight.json"
    proc = run_module("kbctrl.sim", "--f", "1.5", "--t-end", "20", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["turn_radius_m"] is None and data["alpha_rad"] == 0
    assert data["final"]["v"] == 0 and data["final"]["r"] == 0 and data["final"]["u"] > 0


def test_alpha_deg_and_coupled_fidelity(tmp_path):
    out = tmp_path / "c.json"
    proc = run_module("kbctrl.sim", "--alpha-deg", "-20", "--xbr-frac", "0.2", "--fidelity", "coupled",
                      "--t-end", "30", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["fidelity"] == "coupled" and data["final"]["r"] < 0  # negative alpha turns to port


@pytest.mark.parametrize("args,fragment", [
    (["--theta-end", "50"], "--theta-end"),
    (["--theta-end", "0"], "--theta-end"),
    (["--f", "5"], "f_max"),
    (["--f", "nan"], "finite"),
    (["--xbr-frac", "0", "--theta-end", "30"], "--xbr-frac"),
    (["--xbr-frac", "1.5"], "--xbr-frac"),
    (["--t-end", "-1"], "--t-end"),
    (["--turn-at", "80", "--t-end", "60", "--theta-end", "30"], "--turn-at"),
    (["--alpha-deg", "80", "--xbr-frac", "0.5"], "theta_end_max"),
])
def test_bad_options_exit_2(tmp_path, args, fragment):
    out = tmp_path / "never.json"
    assert_user_error(run_module("kbctrl.sim", *args, "--json", str(out)), fragment)
    assert not out.exists()
