"""LQR and PID: stability over the envelope, specs met, nonlinear steps, anti-windup, the CLI."""
import dataclasses
import json
import math

import control
import numpy as np
import pytest

from kbctrl.analysis import cli as analysis_cli
from kbctrl.analysis import loops as analysis
from kbctrl.design import lqr, pid
from kbctrl.design.linearize import linearize, trim_straight
from kbctrl.design.servo import closed_loop, feedback_poles, plant
from kbctrl.errors import run_cli
from kbctrl.model.fin import coupling_excess
from kbctrl.model.params import load_params
from kbctrl.sim.simulator import Schedule, Simulator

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
        td = g.heading_td_s
        c_psi = g.heading_kp * (1 + 1 / (g.heading_ti_s * s) + td * s / (1 + td * s / g.heading_n))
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
        run_cli(analysis_cli.main, argv)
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
    assert _cli(["--controller", "pid", "--controller-config", str(gains_path), "--json", str(b)], capsys)[0] == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["design"]["tuned"] and not db["design"]["tuned"]
    for loop, gains in da["design"]["gains"].items():
        got = db["design"]["gains"][loop]
        assert set(got) == set(gains)
        for key, value in gains.items():
            # Gains are numbers; a loop's derivative mode is a word ("filtered"), compared as it is.
            assert got[key] == (pytest.approx(value, rel=1e-12) if isinstance(value, float) else value), key
    assert db["loops"]["heading"]["pm_deg"] == pytest.approx(PID_CFG.heading.phase_margin_deg, abs=0.1)


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("args, message", [
    (["--controller", "lqr", "--xbr-frac", "0"], "x_br0"),
    (["--controller", "pid", "--f", "3.5"], "cruise envelope"),
    (["--controller", "lqr", "--f", "0.2"], "cruise envelope"),
    (["--controller", "mpc"], "invalid choice"),
    (["--controller", "lqr", "--f", "abc"], "invalid float"),
    (["--controller", "lqr", "--fidelity", "exact"], "invalid choice"),
    (["--controller", "pid", "--fidelity", "exact"], "invalid choice"),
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
    code, cap = _cli(["--controller", "lqr", "--controller-config", cfg, "--json", str(out)], capsys)
    assert code == 2 and "positive definite" in cap.err and len(cap.err.strip().splitlines()) == 1
    assert not out.exists()


def test_scheduled_lqr_tracks_a_speed_change_across_the_table():
    """From the 1 Hz trim to a speed whose trim is near 2 Hz: the gains are interpolated along the way."""
    trim = trim_straight(P, 1.0, X_BR0)
    u_target = trim_straight(P, 1.9, X_BR0).u0_m_s
    ctrl = lqr.controller_from_config(P, LQR_CFG, 1.0, X_BR0, u_ref=u_target, psi_ref=0.0, scheduled=True)
    assert len(ctrl.designs) == len(LQR_CFG.schedule_f0_hz)
    from kbctrl.sim.simulator import Simulator
    res = Simulator(P).run(trim.s, ctrl, 40.0)
    assert abs(res.states[-1, 3] - u_target) < 0.02 * (u_target - trim.u0_m_s)
    assert res.inputs[-1, 0] == pytest.approx(1.9, abs=0.02)  # the trim frequency of the new speed
    assert np.max(np.abs(res.states[:, 2])) < 1e-9  # heading untouched by a speed change
    _check_log(res, ctrl.limits)


# --- Both fidelities, gain schedules ------------------------------------------------------------


CFG = {fid: {"lqr": lqr.load_lqr_config(fidelity=fid), "pid": pid.load_pid_config(fidelity=fid)}
       for fid in ("paper", "coupled")}


@pytest.fixture(scope="module")
def schedules():
    return {(fid, kind): (lqr.schedule_lqr(P, cfgs["lqr"], X_BR0) if kind == "lqr" else
                          pid.schedule_pid(P, cfgs["pid"], X_BR0))
            for fid, cfgs in CFG.items() for kind in ("lqr", "pid")}


@pytest.fixture(scope="module")
def coupled_setups():
    return {"lqr": analysis.setup_lqr(P, CFG["coupled"]["lqr"], 2.0, X_BR0),
            "pid": analysis.setup_pid(P, CFG["coupled"]["pid"], 2.0, X_BR0)}


def test_the_coupled_block_changes_only_what_it_names():
    for kind in ("lqr", "pid"):
        paper, coupled = CFG["paper"][kind], CFG["coupled"][kind]
        assert paper.damping == "describing_function" and coupled.damping == "none"
        assert paper.fidelity == "paper" and coupled.fidelity == "coupled"
        assert paper.dt_s == coupled.dt_s and paper.schedule_f0_hz == coupled.schedule_f0_hz
    assert CFG["paper"]["lqr"].q == CFG["coupled"]["lqr"].q
    assert CFG["paper"]["pid"].surge == CFG["coupled"]["pid"].surge
    assert CFG["paper"]["pid"].derivative == "filtered" and CFG["coupled"]["pid"].derivative == "yaw_rate"
    with pytest.raises(ValueError, match="loaded for the paper fidelity"):
        lqr.schedule_lqr(P, CFG["paper"]["lqr"], X_BR0, fidelity="coupled")


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_closed_loops_are_stable_at_every_scheduled_f0(kind, fidelity, schedules):
    designs = schedules[(fidelity, kind)]
    cfg = CFG[fidelity][kind]
    assert sorted(d.f0_hz for d in designs) == list(cfg.schedule_f0_hz)
    for d in designs:
        law = d.law()
        # The design model and the exact Jacobian (paper: without its sway pole, 0 there, which no controller
        # moves), continuous and sampled at dt_s.
        cl = closed_loop(plant(d.lin), law)
        assert np.all(np.linalg.eigvals(cl.A).real < 0), d.f0_hz
        assert np.all(np.abs(np.linalg.eigvals(control.sample_system(cl, cfg.dt_s).A)) < 1), d.f0_hz
        assert np.all(feedback_poles(plant(d.lin, design=False), law).real < 0), d.f0_hz
        if fidelity == "coupled":
            assert np.max(d.lin.open_loop_poles.real) > 0.1 * d.f0_hz  # the plant held is unstable
            assert d.lin.damping.method == "none"
            np.testing.assert_array_equal(d.lin.A_design, d.lin.A)
            if kind == "lqr":
                # v is a design state: the closed loop on the plant is control.lqr's own, eigenvalue for eigenvalue.
                assert "v" in d.states
                got = np.linalg.eigvals(cl.A)
                for z in d.eig:
                    assert np.min(np.abs(got - z)) < 1e-8 * max(1.0, abs(z)), (d.f0_hz, z)


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_scheduled_pid_is_one_loop_in_the_vessels_own_time(fidelity, schedules):
    """Retuned to crossover x f0 / 2 Hz: Kp the same at every f0, Ti and Td scale with 1 / f0, spec met."""
    designs = schedules[(fidelity, "pid")]
    cfg = CFG[fidelity]["pid"]
    ref = next(d for d in designs if d.f0_hz == cfg.spec_f0_hz).gains
    for d in designs:
        g, k = d.gains, d.f0_hz / cfg.spec_f0_hz
        assert g.heading_kp == pytest.approx(ref.heading_kp, rel=1e-6)
        assert g.surge_kp == pytest.approx(ref.surge_kp, rel=1e-6)
        assert g.heading_ti_s * k == pytest.approx(ref.heading_ti_s, rel=1e-6)
        assert g.heading_td_s * k == pytest.approx(ref.heading_td_s, rel=1e-6)
        assert g.surge_ti_s * k == pytest.approx(ref.surge_ti_s, rel=1e-6)
        su = analysis.Setup("pid", d.lin, d.law(), analysis.InputLimits.at(P, X_BR0, cfg.f_min_hz), cfg.dt_s,
                            lambda *a, **kw: None)
        m = analysis.analyse_loops(su)["heading"].margins
        assert m["wc_rad_s"] == pytest.approx(cfg.heading.crossover_rad_s * k, rel=1e-3)
        assert m["pm_deg"] == pytest.approx(cfg.heading.phase_margin_deg, abs=0.1)


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_pid_held_from_cruise_is_unstable_at_half_a_hertz_and_the_schedule_is_not(fidelity):
    rows = analysis.envelope_margins(P, "pid", CFG[fidelity]["pid"], X_BR0, 2.0)
    low = next(r for r in rows if r["f0_hz"] == 0.5)
    assert low["held"]["max_real_pole"] > 0 and low["held"]["heading"]["pm_deg"] < 0
    assert all(max(r["max_real_pole"], r["max_real_pole_exact"]) < 0 for r in rows)
    cruise = next(r for r in rows if r["f0_hz"] == 2.0)
    assert cruise["held"] == {k: cruise[k] for k in cruise["held"]}  # at its own trim the held design is the one


def test_coupled_vessel_with_the_fin_straight_spirals():
    """What the controllers hold: with alpha = 0 a small yaw nudge grows into a steady turn."""
    trim = trim_straight(P, 2.0, X_BR0, "coupled")
    s0 = trim.s.copy()
    s0[5] = 0.01
    res = Simulator(P, fidelity="coupled").run(s0, Schedule.constant(trim.a), 60.0)
    assert abs(res.states[-1, 5]) > 10 * 0.01
    paper = Simulator(P).run(s0, Schedule.constant(trim.a), 60.0)
    assert abs(paper.states[-1, 5]) < 0.01  # the paper fidelity's yaw decays


@pytest.mark.parametrize("kind", ["lqr", "pid"])
def test_nonlinear_30_deg_heading_step_settles_on_the_coupled_vessel(kind, coupled_setups):
    su = coupled_setups[kind]
    assert su.fidelity == "coupled"
    st = analysis.step_run(P, su, "heading", math.radians(30), 100.0)
    assert st.sim.fidelity == "coupled"
    assert abs(st.y_nonlinear[-1] - st.amplitude) <= analysis.SETTLING_BAND * st.amplitude
    assert st.nonlinear["settling_s"] is not None and st.nonlinear["settling_s"] < 80.0
    assert np.max(np.abs(st.sim.states[:, 4])) < 0.05 and abs(st.sim.states[-1, 5]) < 1e-3  # no spiral left
    _check_log(st.sim, su.limits)


def test_scheduled_pid_interpolates_and_tracks_a_speed_change(schedules):
    designs = schedules[("paper", "pid")]
    lo, hi = designs[2], designs[3]  # 1.0 and 1.5 Hz
    ctrl = pid.PIDController(designs[0].gains, 1.0, analysis.InputLimits.at(P, X_BR0, 0.25), 0.1, 0.0,
                             schedule=designs)
    c_lo, c_mid = ctrl.coefficients(lo.u0_m_s), ctrl.coefficients(0.5 * (lo.u0_m_s + hi.u0_m_s))
    assert c_lo["kp"] == pytest.approx(lo.gains.heading_kp) and c_lo["ki"] == pytest.approx(
        lo.gains.heading_kp / lo.gains.heading_ti_s)
    assert c_mid["ki"] == pytest.approx(0.5 * (c_lo["ki"] + ctrl.coefficients(hi.u0_m_s)["ki"]))
    assert ctrl.feedforward_hz(hi.u0_m_s) == pytest.approx(1.5)
    trim = trim_straight(P, 1.0, X_BR0)
    u_target = trim_straight(P, 1.9, X_BR0).u0_m_s
    cfg = CFG["paper"]["pid"]
    lin = linearize(P, trim, damping=cfg.damping, amplitude_frac=cfg.amplitude_frac)
    ctrl, _ = pid.controller_from_config(lin, cfg, P, u_ref=u_target, scheduled=True)
    res = Simulator(P).run(trim.s, ctrl, 40.0)
    assert abs(res.states[-1, 3] - u_target) < 0.02 * (u_target - trim.u0_m_s)
    assert res.inputs[-1, 0] == pytest.approx(1.9, abs=0.02)
    _check_log(res, ctrl.limits)


def test_yaw_rate_pid_law_and_controller_agree(coupled_setups):
    """The coupled PID's derivative is the measured yaw rate: K(s) on psi plus s times K(s) on r is the PID."""
    su = coupled_setups["pid"]
    g = pid.PIDGains(**analysis._flat_gains(su.design["gains"]))
    assert math.isinf(g.heading_n) and g.derivative == "yaw_rate"
    K = su.law.feedback()
    for w in (0.01, 0.75, 3.0):
        s = 1j * w
        Kw = np.asarray(K(s))
        c_psi = g.heading_kp * (1 + 1 / (g.heading_ti_s * s) + g.heading_td_s * s)
        assert Kw[1, 0] + s * Kw[1, 3] == pytest.approx(c_psi, rel=1e-10)
    trim = su.lin.trim
    ctrl = su.make(trim.u0_m_s, math.radians(5))
    x = trim.s.copy()
    x[2], x[5] = math.radians(1), 0.004
    _, _, alpha = ctrl(0.0, x)
    da = su.law.Dy @ np.array([x[2], 0.0, 0.0, x[5]]) + su.law.Dr @ np.array([0.0, math.radians(5)])
    assert alpha == pytest.approx(float(da[1]), rel=1e-9)


def test_cli_coupled_json_open_loop_poles_are_the_eigenvalues_of_A(tmp_path, capsys):
    out = tmp_path / "c.json"
    code, cap = _cli(["--controller", "pid", "--fidelity", "coupled", "--scheduled", "--t-heading", "30",
                      "--t-surge", "5", "--json", str(out)], capsys)
    assert code == 0 and "coupled fidelity" in cap.out
    data = json.loads(out.read_text())
    assert data["fidelity"] == "coupled" and data["damping"]["method"] == "none"
    assert data["damping"]["fidelity"] == "coupled"
    eig = np.linalg.eigvals(np.array(data["A"]))
    got = np.array([complex(re, im) for re, im in data["open_loop_poles"]])
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(eig), atol=1e-10)
    assert max(p[0] for p in data["open_loop_poles"]) > 0.2  # the unstable sway-yaw pole at 2 Hz
    assert all(p[0] < 0 for p in data["closed_loop_poles"]) and all(p[0] < 0 for p in data["closed_loop_poles_exact"])
    assert data["design"]["scheduled"] and data["design"]["schedule_f0_hz"] == list(PID_CFG.schedule_f0_hz)
    assert [r["f0_hz"] for r in data["envelope"]] == list(PID_CFG.schedule_f0_hz)
    lin = linearize(P, trim_straight(P, 2.0, X_BR0, "coupled"), "coupled", damping="none")
    np.testing.assert_allclose(data["A"], lin.A)


def test_cli_gains_tuned_on_one_fidelity_are_refused_on_the_other(tmp_path, capsys):
    gains = tmp_path / "g.yaml"
    args = ["--controller", "pid", "--t-heading", "5", "--t-surge", "5"]
    assert _cli(args + ["--fidelity", "coupled", "--write-gains", str(gains)], capsys)[0] == 0
    out = tmp_path / "never.json"
    code, cap = _cli(args + ["--controller-config", str(gains), "--json", str(out)], capsys)
    assert code == 2 and "tuned on the coupled fidelity" in cap.err and len(cap.err.strip().splitlines()) == 1
    assert not out.exists()
    code, cap = _cli(args + ["--fidelity", "coupled", "--controller-config", str(gains), "--scheduled"], capsys)
    assert code == 2 and "fixed gains" in cap.err


def test_cli_bad_coupled_block_is_one_line(tmp_path, capsys):
    text = lqr.DEFAULT_LQR_CONFIG.read_text().replace("  damping:\n    method: none", "  damping:\n    method: exact")
    cfg = _write(tmp_path, "lqr.yaml", text)
    code, cap = _cli(["--controller", "lqr", "--controller-config", cfg], capsys)  # checked even for the paper fidelity
    assert code == 2 and "(coupled): damping: method" in cap.err and len(cap.err.strip().splitlines()) == 1
    cfg = _write(tmp_path, "lqr2.yaml", lqr.DEFAULT_LQR_CONFIG.read_text() + "  horizon: 3\n")
    code, cap = _cli(["--controller", "lqr", "--controller-config", cfg], capsys)
    assert code == 2 and "coupled: unknown key 'horizon'" in cap.err
