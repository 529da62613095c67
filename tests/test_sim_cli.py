"""``python -m kbctrl.sim``: its JSON keys, files and its refusals."""
import json
import math

import pytest

from kbctrl.model.fin import alpha_from_theta_end

from conftest import assert_user_error, run_module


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
    (["--current", "0.1"], "--current expects 2"),
    (["--current", "0.1,0,0"], "--current expects 2"),
    (["--current", "north,east"], "--current expects 2"),
    (["--current", "nan,0"], "--current expects 2"),
    (["--current", "0.1,-inf"], "--current expects 2"),
    (["--current", ""], "--current expects 2"),
    (["--init", "0,0,0"], "--init expects 6"),
    (["--init", "0,0,0,0.1,0,0,0"], "--init expects 6"),
    (["--init", "0,0,0,fast,0,0"], "--init expects 6"),
    (["--init", "0,0,inf,0,0,0"], "--init expects 6"),
])
def test_bad_options_exit_2(tmp_path, args, fragment):
    out = tmp_path / "never.json"
    csv = tmp_path / "never.csv"
    assert_user_error(run_module("kbctrl.sim", *args, "--json", str(out), "--csv", str(csv),
                                 "--plot", str(tmp_path / "plots")), fragment)
    assert not out.exists() and not csv.exists() and not (tmp_path / "plots").exists()


def read_csv(path):
    import numpy as np
    return np.genfromtxt(path, delimiter=",", names=True)


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_uniform_current_shifts_the_track_by_c_t(tmp_path, fidelity):
    # The forces depend on the velocity through the water only, so a uniform current c moves the whole
    # run by c t: ground track = water track + c t, heading identical, body velocity + c in the body frame.
    # The current run starts with the still-water run's velocity through the water plus the current.
    import numpy as np
    c_n, c_e = 0.04, -0.07
    psi0, u0, v0, r0 = 0.4, 0.12, -0.01, 0.03
    u_c0 = c_n * math.cos(psi0) + c_e * math.sin(psi0)
    v_c0 = -c_n * math.sin(psi0) + c_e * math.cos(psi0)
    common = ["--f", "2", "--turn-at", "5", "--xbr-frac", "0.133", "--theta-end", "40", "--t-end", "30",
              "--fidelity", fidelity]
    runs = {}
    for name, extra in (("still", ["--init", f"1,-2,{psi0},{u0},{v0},{r0}"]),
                        ("current", ["--init", f"1,-2,{psi0},{u0 + u_c0},{v0 + v_c0},{r0}",
                                     "--current", f"{c_n},{c_e}"])):
        proc = run_module("kbctrl.sim", *common, *extra, "--json", str(tmp_path / f"{name}.json"),
                          "--csv", str(tmp_path / f"{name}.csv"))
        assert proc.returncode == 0, proc.stderr
        runs[name] = (json.loads((tmp_path / f"{name}.json").read_text()), read_csv(tmp_path / f"{name}.csv"))
    (js, a), (jc, b) = runs["still"], runs["current"]
    assert jc["current_m_s"] == {"north": c_n, "east": c_e} and js["current_m_s"] == {"north": 0, "east": 0}
    assert jc["init"]["psi"] == psi0 and jc["init"]["u"] == pytest.approx(u0 + u_c0)
    assert a["x_m"][0] == 1 and a["y_m"][0] == -2 and a["psi_rad"][0] == psi0  # the run starts at --init
    t = a["t_s"]
    assert np.array_equal(t, b["t_s"])
    tol = 1e-7  # the CSV keeps 10 digits; the two codings of the run agree in RK4 to about 1e-12
    assert np.max(np.abs(b["x_m"] - (a["x_m"] + c_n * t))) < tol
    assert np.max(np.abs(b["y_m"] - (a["y_m"] + c_e * t))) < tol
    assert np.max(np.abs(b["psi_rad"] - a["psi_rad"])) < tol
    psi = a["psi_rad"]
    assert np.max(np.abs(b["u_m_s"] - (a["u_m_s"] + c_n * np.cos(psi) + c_e * np.sin(psi)))) < tol
    assert np.max(np.abs(b["v_m_s"] - (a["v_m_s"] - c_n * np.sin(psi) + c_e * np.cos(psi)))) < tol
    assert np.max(np.abs(b["r_rad_s"] - a["r_rad_s"])) < tol
    assert np.max(np.abs(b["M_yaw_Nm"] - a["M_yaw_Nm"])) < 1e-6  # the fin feels the same water
    # The current moves the ground track: by 30 s it is c t = 2.4 m away, far beyond the tolerance.
    assert math.hypot(jc["final"]["x"] - js["final"]["x"], jc["final"]["y"] - js["final"]["y"]) > 2.0
    # The summary's through-water state is the still-water run's state, and the steady state is the same.
    for key in ("x", "y", "psi", "u", "v", "r"):
        assert jc["final_through_water"][key] == pytest.approx(js["final"][key], abs=tol)
        assert js["final_through_water"][key] == js["final"][key]
    assert jc["steady"] == js["steady"] and jc["turn_radius_m"] == js["turn_radius_m"]
    assert jc["steady_frame"] == "water"


def test_negative_current_and_init_values_are_taken_as_values(tmp_path):
    out = tmp_path / "neg.json"
    proc = run_module("kbctrl.sim", "--current", "-0.05,0.02", "--init", "-1,0,-0.5,0,0,0", "--t-end", "5",
                      "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["current_m_s"] == {"north": -0.05, "east": 0.02}
    assert data["init"] == {"x": -1, "y": 0, "psi": -0.5, "u": 0, "v": 0, "r": 0}
