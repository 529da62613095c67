"""LQR and PID: stability over the envelope, specs met, nonlinear steps, anti-windup, the CLI."""
import dataclasses
import json
import math

import control
import numpy as np
import pytest

from kbctrl import analysis, lqr, pid
from kbctrl.errors import run_cli
from kbctrl.fin import coupling_excess
from kbctrl.linearize import linearize, trim_straight
from kbctrl.params import load_params
from kbctrl.servo import closed_loop, plant

P = load_params()
X_BR0 = 0.133 * P.l_fin_m
LQR_CFG = lqr.load_lqr_config()
PID_CFG = pid.load_pid_config()


@pytest.fixture(scope="module")
def setups():
    return {"lqr": analysis.setup_lqr(P, LQR_CFG, 2.0, X_BR0),
            "pid": analysis.setup_pid(P, PID_CFG, 2.0, X_BR0)}


def test_lqr_closed_loop_is_stable_at_every_scheduled_f0():
    designs = lqr.schedule_lqr(P, LQR_CFG, X_BR0)
    assert [d.f0_hz for d in designs] == list(LQR_CFG.schedule_f0_hz)
    for d in designs:
        assert np.all(d.eig.real < 0), d.f0_hz
        # The same design closed on the plant (with sway) through its linear law, and sampled at dt_s.
        cl = closed_loop(plant(d.lin), d.law())
        assert np.all(np.linalg.eigvals(cl.A).real < 0), d.f0_hz
        cl_d = control.sample_system(cl, LQR_CFG.dt_s)
        assert np.all(np.abs(np.linalg.eigvals(cl_d.A)) < 1), d.f0_hz
        # The linear law closed on the plant has control.lqr's eigenvalues plus the sway pole -d_v.
        expected = np.r_[d.eig, -d.lin.damping.sway_1_s]
        got = np.linalg.eigvals(cl.A)
        for z in expected:
            assert np.min(np.abs(got - z)) < 1e-8 * max(1.0, abs(z)), (d.f0_hz, z)


def test_scheduled_gains_interpolate_between_designs():
    designs = lqr.schedule_lqr(P, LQR_CFG, X_BR0, f0_grid_hz=(1.0, 2.0))
    ctrl = lqr.LQRController(designs, analysis.InputLimits.at(P, X_BR0, 0.25), 0.1, 0.0)
    np.testing.assert_allclose(ctrl.gains(designs[0].u0_m_s), designs[0].K)
    mid = 0.5 * (designs[0].u0_m_s + designs[1].u0_m_s)
    np.testing.assert_allclose(ctrl.gains(mid), 0.5 * (designs[0].K + designs[1].K))
    np.testing.assert_allclose(ctrl.gains(10.0), designs[1].K)  # clamped beyond the table
    # The yaw authority grows ~ f^2, so the heading gain needed falls with f.
    assert designs[1].K[1, 1] < designs[0].K[1, 1]


def test_pid_meets_its_crossover_and_phase_margin_spec(setups):
    loops = analysis.analyse_loops(setups["pid"])
    for name, spec in (("heading", PID_CFG.heading), ("surge", PID_CFG.surge)):
        m = loops[name].margins
        assert m["pm_deg"] == pytest.approx(spec.phase_margin_deg, abs=0.1), name
        assert m["wc_rad_s"] == pytest.approx(spec.crossover_rad_s, rel=1e-3), name


def test_pid_law_is_the_stated_filtered_pid(setups):
    g = pid.tune(setups["pid"].lin, PID_CFG)
    K = g.law().feedback()  # da = -K(s) dy, inputs (psi, u, v, r), outputs (f, alpha)
    for w in (0.01, 0.2, 3.0):
        s = 1j * w
        c_psi = g.heading_kp * (1 + 1 / (g.heading_ti_s * s) + g.heading_td_s * s / (1 + g.heading_td_s * s / g.heading_n))
        c_u = g.surge_kp * (1 + 1 / (g.surge_ti_s * s))
        Kw = np.asarray(K(s))
        assert Kw[1, 0] == pytest.approx(c_psi, rel=1e-10)
        assert Kw[0, 1] == pytest.approx(c_u, rel=1e-10)
        assert abs(Kw[0, 0]) < 1e-14 and abs(Kw[1, 1]) < 1e-14


def test_infeasible_pid_spec_is_a_user_error(setups):
    cfg = dataclasses.replace(PID_CFG, heading=pid.LoopSpec(0.2, 85.0))
    with pytest.raises(pid.UserError, match="heading PID"):
        pid.tune(setups["pid"].lin, cfg)


def test_pid_gains_round_trip_through_yaml(tmp_path, setups):
    g = pid.tune(setups["pid"].lin, PID_CFG)
    path = pid.write_gains_yaml(tmp_path / "gains.yaml", PID_CFG, g, {"f0_hz": 2.0, "x_br0_m": X_BR0})
    cfg = pid.load_pid_config(path)
    for a, b in zip(dataclasses.astuple(cfg.gains), dataclasses.astuple(g)):
        assert a == pytest.approx(b, rel=1e-12)
    ctrl, used = pid.controller_from_config(setups["pid"].lin, cfg, P)
    assert used is cfg.gains


def test_lqr_controller_matches_its_linear_law_at_the_first_sample(setups):
    su = setups["lqr"]
    trim = su.lin.trim
    ctrl = su.make(trim.u0_m_s + 0.01, math.radians(5))
    s = trim.s.copy()
    s[2] += math.radians(1)
    s[3] -= 0.002
    s[5] = 0.003
    f, x_br, alpha = ctrl(0.0, s)
    dy = np.array([s[2], s[3] - trim.u0_m_s, 0.0, s[5]])
    dr = np.array([0.01, math.radians(5)])
    da = su.law.Dy @ dy + su.law.Dr @ dr
    assert f == pytest.approx(trim.f0_hz + da[0], rel=1e-9)
    assert alpha == pytest.approx(da[1], rel=1e-9)
    assert x_br == X_BR0


def _check_log(res, limits):
    f, x_br, alpha = res.inputs.T
    assert np.all(f >= limits.f_min_hz - 1e-12) and np.all(f <= limits.f_max_hz + 1e-12)
    assert np.all(np.abs(alpha) <= limits.alpha_max_rad + 1e-12)
    np.testing.assert_array_equal(x_br, X_BR0)
    assert np.all(coupling_excess(x_br, alpha, P) <= 1e-12)


@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_nonlinear_30_deg_heading_step_settles_within_2_deg_inside_the_limits(kind, setups):
    st = analysis.step_run(P, setups[kind], "heading", math.radians(30), 100.0)
    err_deg = np.degrees(st.y_nonlinear - st.amplitude)
    last = st.t_s >= st.t_s[-1] - 20.0
    assert np.all(np.abs(err_deg[last]) < 2.0)
    assert np.max(np.degrees(st.y_nonlinear)) > 29.0  # it did turn
    _check_log(st.sim, setups[kind].limits)
    # The step's nonlinear metrics exist and the heading turned to starboard (alpha > 0 first).
    assert st.nonlinear["settling_s"] is not None and st.nonlinear["rise_s"] > 0
    assert st.sim.inputs[0, 2] > 0


@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_anti_windup_reduces_overshoot_under_saturation(kind, setups):
    su = setups[kind]
    step = math.radians(120)
    with_aw = analysis.step_run(P, su, "heading", step, 90.0, anti_windup=True)
    without = analysis.step_run(P, su, "heading", step, 90.0, anti_windup=False)
    assert with_aw.as_dict()["saturated_fraction"] > 0.1  # saturation is active
    os_aw = np.max(with_aw.y_nonlinear) - step
    os_no = np.max(without.y_nonlinear) - step
    assert os_aw < os_no
    _check_log(with_aw.sim, su.limits)
    _check_log(without.sim, su.limits)


def test_small_surge_step_linear_and_nonlinear_agree(setups):
    """Surge has true linear damping at the trim: a small step is predicted by the linear model."""
    st = analysis.step_run(P, setups["pid"], "surge", 0.005, 20.0)
    assert np.max(np.abs(st.y_nonlinear - st.y_linear)) < 0.05 * 0.005


def test_step_metrics_of_a_known_response():
    t = np.linspace(0, 10, 10001)
    y = 1 - np.exp(-t)  # first order, tau = 1 s: rise 10-90 % = ln 9, settling 2 % = ln 50
    m = analysis.step_metrics(t, y, 1.0)
    assert m["rise_s"] == pytest.approx(math.log(9), abs=2e-3)
    assert m["settling_s"] == pytest.approx(math.log(50), abs=2e-3)
    assert m["overshoot_pct"] == pytest.approx(0.0, abs=1e-9)
    never = analysis.step_metrics(t, 0.5 * y, 1.0)  # saturated: never reaches the step
    assert never["rise_s"] is None and never["settling_s"] is None


def test_margins_ignore_crossings_beyond_the_nyquist_frequency():
    L = control.tf([1.0], [1.0, 1.0, 0.0]) * control.tf([1.0], [1e-6, 1.0])  # -180 deg near 1e3 rad/s
    assert math.isfinite(analysis.margins(control.ss(L), 1e6)["gm_db"])
    assert analysis.margins(control.ss(L), 10.0)["gm_db"] == math.inf
    m = analysis.margins(control.ss(control.tf([1.0], [1.0, 0.0])), 100.0)  # L = 1/s
    assert m["pm_deg"] == pytest.approx(90.0) and m["wc_rad_s"] == pytest.approx(1.0)
    assert m["gm_db"] == math.inf and m["sm"] == pytest.approx(1.0, abs=1e-4)  # |1 + 1/(jw)| >= 1


def _cli(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        run_cli(analysis.main, argv)
    return exc.value.code, capsys.readouterr()


def test_cli_json_has_the_public_keys(tmp_path, capsys):
    out = tmp_path / "a.json"
    code, _ = _cli(["--controller", "lqr", "--json", str(out)], capsys)
    assert code == 0
    data = json.loads(out.read_text())
    assert set(data["trim"]) >= {"state", "input"}
    assert np.shape(data["A"]) == (6, 6) and np.shape(data["B"]) == (6, 3)
    assert data["damping"]["method"] == "describing_function"
    for loop in ("heading", "surge"):
        assert set(data["loops"][loop]) >= {"gm_db", "pm_deg", "wc_rad_s"}
        assert set(data["step"][loop]) >= {"rise_s", "overshoot_pct", "settling_s"}
    assert all(len(p) == 2 and p[0] < 0 for p in data["closed_loop_poles"])
    lin = linearize(P, trim_straight(P, 2.0, X_BR0))
    np.testing.assert_allclose(data["A"], lin.A)
    np.testing.assert_allclose(data["B"], lin.B)


def test_cli_pid_gains_written_and_read_back(tmp_path, capsys):
    gains_path, a, b = tmp_path / "gains.yaml", tmp_path / "a.json", tmp_path / "b.json"
    assert _cli(["--controller", "pid", "--json", str(a), "--write-gains", str(gains_path)], capsys)[0] == 0
    assert _cli(["--controller", "pid", "--config", str(gains_path), "--json", str(b)], capsys)[0] == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["design"]["tuned"] and not db["design"]["tuned"]
    for loop, gains in da["design"]["gains"].items():
        assert db["design"]["gains"][loop] == pytest.approx(gains, rel=1e-12)
    assert db["loops"]["heading"]["pm_deg"] == pytest.approx(PID_CFG.heading.phase_margin_deg, abs=0.1)


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("args, message", [
    (["--controller", "lqr", "--xbr-frac", "0"], "x_br0"),
    (["--controller", "pid", "--f", "3.5"], "cruise envelope"),
    (["--controller", "lqr", "--f", "0.2"], "cruise envelope"),
    (["--controller", "mpc"], "unknown controller"),
    (["--controller", "lqr", "--f", "abc"], "invalid float"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys):
    out = tmp_path / "never.json"
    code, cap = _cli(args + ["--json", str(out)], capsys)
    assert code == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not out.exists() and cap.out == ""


@pytest.mark.parametrize("old, new", [("    r: 1000.0", "    r: -1.0"), ("    f: 4.0", "    f: 0.0")])
def test_cli_non_positive_definite_weight(old, new, tmp_path, capsys):
    text = lqr.DEFAULT_LQR_CONFIG.read_text()
    assert old in text
    cfg = _write(tmp_path, "lqr.yaml", text.replace(old, new, 1))
    out = tmp_path / "never.json"
    code, cap = _cli(["--controller", "lqr", "--config", cfg, "--json", str(out)], capsys)
    assert code == 2 and "positive definite" in cap.err and len(cap.err.strip().splitlines()) == 1
    assert not out.exists()


def test_scheduled_lqr_tracks_a_speed_change_across_the_table():
    """From the 1 Hz trim to a speed whose trim is near 2 Hz: the gains are interpolated along the way."""
    trim = trim_straight(P, 1.0, X_BR0)
    u_target = trim_straight(P, 1.9, X_BR0).u0_m_s
    ctrl = lqr.controller_from_config(P, LQR_CFG, 1.0, X_BR0, u_ref=u_target, psi_ref=0.0, scheduled=True)
    assert len(ctrl.designs) == len(LQR_CFG.schedule_f0_hz)
    from kbctrl.simulate import Simulator
    res = Simulator(P).run(trim.s, ctrl, 40.0)
    assert abs(res.states[-1, 3] - u_target) < 0.02 * (u_target - trim.u0_m_s)
    assert res.inputs[-1, 0] == pytest.approx(1.9, abs=0.02)  # the trim frequency of the new speed
    assert np.max(np.abs(res.states[:, 2])) < 1e-9  # heading untouched by a speed change
    _check_log(res, ctrl.limits)
