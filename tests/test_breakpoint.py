"""The breaking-point optimiser: the paper's 13-20 % claim, grids, gradients, turns through the simulator, CLI."""
import json
import math

import numpy as np
import pytest

from kbctrl.breakpoint.optimise import (
    _yaw_moment_solver,
    cruise_speed,
    optimise_breakpoint,
    yaw_moment,
    yaw_moment_function,
    yaw_moment_map,
)
from kbctrl.errors import UserError
from kbctrl.model.dynamics import NO_TERMS, CoupledTerms, build_model, model_for, param_vector
from kbctrl.model.fin import alpha_from_theta_end, ray_positions
from kbctrl.model.geometry import fit_circle
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import steady_state

from conftest import assert_user_error, run_module

RAD = math.radians


def model_yaw_moment(params, x_br, theta_deg, f, u=0.0, v=0.0, fidelity="paper", terms=None):
    """M_yaw straight from the model's forces Function (numeric alpha from kbctrl.model.fin), vectorised."""
    x_br = np.atleast_1d(np.asarray(x_br, dtype=float))
    n = x_br.size
    alpha = alpha_from_theta_end(RAD(theta_deg), x_br, params)
    s = np.tile(np.array([[0, 0, 0, u, v, 0.0]]).T, (1, n))
    a = np.vstack([np.full(n, f), x_br, alpha])
    fn = model_for(params, fidelity, terms).forces.map(n)
    tau = fn(s, a, np.tile(param_vector(params).reshape(-1, 1), (1, n)), np.zeros((2, n)))[0]
    return np.asarray(tau)[2]


@pytest.mark.parametrize("theta_deg", [30, 40, 45])
def test_static_optimum_in_the_papers_band_and_on_a_dense_grid(params, theta_deg):
    res = optimise_breakpoint(params, RAD(theta_deg), 2.0, "yaw-moment", "hover")
    assert 0.13 <= res.xbr_frac <= 0.20  # the paper's Fig. 6 claim
    x = np.linspace(1e-6, params.l_fin_m, 30001)  # every 0.00003 L_fin
    m = model_yaw_moment(params, x, theta_deg, 2.0)
    assert abs(res.xbr_frac - x[np.argmax(m)] / params.l_fin_m) < 1e-3
    assert res.value >= m.max() - 1e-12  # nothing on the dense grid beats it


def test_yaw_moment_against_hand_computation(params):
    # docs/model.md at hover: M_yaw = k x_br V^2 sin(alpha) (l_te - x_br/2), k = 0.5 C_t rho 2 H_fin sin(theta).
    f, x_br, th = 2.0, 0.05, RAD(40)
    k = 0.5 * 0.5 * 1000 * 2 * 0.070 * math.sin(RAD(30))
    alpha = math.atan(0.035 * math.sin(th) / x_br)
    hand = k * x_br * (f * 0.15) ** 2 * math.sin(alpha) * (0.150 - x_br / 2)
    assert float(yaw_moment(params, x_br, th, f)) == pytest.approx(hand, rel=1e-12)


COUPLED_CASES = [CoupledTerms(), CoupledTerms(segment=False), CoupledTerms(True, True, False, False, True)]


@pytest.mark.parametrize("terms", COUPLED_CASES, ids=lambda t: "terms" + t.key)
@pytest.mark.parametrize("theta_deg", [30, 40, 45])
def test_coupled_static_optimum_on_a_dense_grid_of_the_models_moment(params, terms, theta_deg):
    res = optimise_breakpoint(params, RAD(theta_deg), 2.0, fidelity="coupled", terms=terms)
    x = np.linspace(1e-6, params.l_fin_m, 30001)
    m = model_yaw_moment(params, x, theta_deg, 2.0, fidelity="coupled", terms=terms)
    assert abs(res.xbr_frac - x[np.argmax(m)] / params.l_fin_m) < 1e-3
    assert res.value >= m.max() - 1e-12
    # The hover optimum of k x_br V^2 sin(alpha) lever, sin(alpha) = h / sqrt(x_br^2 + h^2), h = h_ref sin(theta_end),
    # solves x^3 + 2 h^2 x = c l_te h^2: c = 2 for the paper's lever l_te - x_br / 2, c = 1 for the segment's own
    # line through the break point, l_te - x_br.
    h = params.h_ref_m * math.sin(RAD(theta_deg))
    c = 1.0 if terms.segment else 2.0
    roots = np.roots([1.0, 0.0, 2 * h ** 2, -c * params.l_te_m * h ** 2])
    x_hand = float(roots[np.abs(roots.imag) < 1e-12].real.max())
    assert res.x_br_m == pytest.approx(x_hand, abs=1e-7)


def test_segment_term_moment_by_hand_and_its_zero_at_l_te(params):
    # With `segment` the trailing segment's thrust acts along its own line through the break point:
    # M = F2 sin(alpha) (l_te - x_br), F2 = k x_br V^2 at hover (the segment's inflow is the wave alone).
    f, th = 2.0, RAD(40)
    k = 0.5 * 0.5 * 1000 * 2 * 0.070 * math.sin(RAD(30))
    seg = CoupledTerms(False, False, False, False, True)
    for x_br in (0.05, 0.2):  # the second lies beyond l_te = 0.15 m: the moment reverses
        alpha = math.atan(0.035 * math.sin(th) / x_br)
        hand = k * x_br * (f * 0.15) ** 2 * math.sin(alpha) * (0.150 - x_br)
        for terms in (seg, CoupledTerms()):
            assert float(yaw_moment(params, x_br, th, f, fidelity="coupled", terms=terms)) == pytest.approx(
                hand, rel=1e-12)
        paper = k * x_br * (f * 0.15) ** 2 * math.sin(alpha) * (0.150 - x_br / 2)
        assert float(yaw_moment(params, x_br, th, f, fidelity="coupled", terms=NO_TERMS)) == pytest.approx(
            paper, rel=1e-12)
    assert float(yaw_moment(params, 0.2, th, f, fidelity="coupled", terms=seg)) < 0
    assert abs(float(yaw_moment(params, params.l_te_m, th, f, fidelity="coupled", terms=seg))) < 1e-15


@pytest.mark.parametrize("u, v", [(0.0, 0.0), (0.12, 0.0), (0.15, -0.02)])
def test_gradient_agrees_with_finite_differences_of_the_model(params, u, v):
    fn = yaw_moment_function(params)
    # The gradient IPOPT itself is given: of the cost -sign(f) M_yaw * scale, here scale = 1.
    nlp_grad = _yaw_moment_solver(params, "paper", None).get_function("nlp_grad_f")
    p = param_vector(params)
    for x_br in (0.01, 0.047, 0.2):
        for theta_deg in (20, 45):
            grad = float(fn(x_br, [RAD(theta_deg), 2.0, u, v], p)[1])
            h = 1e-6
            fd = (model_yaw_moment(params, x_br + h, theta_deg, 2.0, u, v)
                  - model_yaw_moment(params, x_br - h, theta_deg, 2.0, u, v))[0] / (2 * h)
            assert grad == pytest.approx(fd, rel=1e-6, abs=1e-9)
            solver_grad = float(nlp_grad(x_br, np.r_[RAD(theta_deg), 2.0, u, v, p, 1.0])[1])
            assert -solver_grad == pytest.approx(fd, rel=1e-6, abs=1e-9)
    # A wrong derivative (for instance alpha held fixed) would differ by far more:
    alpha = alpha_from_theta_end(RAD(40), 0.047, params)
    frozen = (model_yaw_moment_fixed_alpha(params, 0.047 + 1e-6, alpha, u, v)
              - model_yaw_moment_fixed_alpha(params, 0.047 - 1e-6, alpha, u, v)) / 2e-6
    assert abs(float(fn(0.047, [RAD(40), 2.0, u, v], p)[1]) - frozen) > 1e-3


def model_yaw_moment_fixed_alpha(params, x_br, alpha, u, v):
    s = np.array([0, 0, 0, u, v, 0.0])
    return float(build_model("paper").forces(s, [2.0, x_br, alpha], param_vector(params), [0, 0])[0][2])


def test_static_optimum_grows_with_theta_end_and_cruise_lies_below(params):
    thetas = [10, 20, 30, 40, 45, 50, 60]
    static = [optimise_breakpoint(params, RAD(t), 2.0).x_br_m for t in thetas]
    cruise = [optimise_breakpoint(params, RAD(t), 2.0, flow="cruise").x_br_m for t in thetas]
    assert np.all(np.diff(static) > 0)
    assert all(c < s for c, s in zip(cruise, static))
    # The cruise optimum agrees with the yaw moment taken at the cruise speed explicitly.
    u = cruise_speed(params, 2.0)
    explicit = optimise_breakpoint(params, RAD(40), 2.0, flow=(u, 0.0))
    assert explicit.x_br_m == pytest.approx(cruise[thetas.index(40)], abs=1e-9)


def test_cruise_speed_is_the_straight_swimming_balance(params):
    u = cruise_speed(params, 2.0)
    # Straight swimming: thrust k L_fin (V - u)^2 equals drag X_uu u^2 (docs/model.md), any x_br.
    k = 0.5 * 0.5 * 1000 * 2 * 0.070 * 0.5
    x_uu = 0.5 * 1000 * 0.86 * math.pi * 0.125 * 0.077 / 4
    assert k * 0.3 * (0.3 - u) ** 2 == pytest.approx(x_uu * u ** 2, rel=1e-9)


def test_reversed_wave_mirrors_the_yaw_moment(params):
    fwd = optimise_breakpoint(params, RAD(40), 2.0)
    rev = optimise_breakpoint(params, RAD(40), -2.0)
    assert rev.x_br_m == pytest.approx(fwd.x_br_m, abs=1e-7)
    assert rev.value == pytest.approx(-fwd.value, rel=1e-9)


def test_best_ray_is_the_best_of_the_fifteen_rays(params):
    rays = ray_positions(params)
    res = optimise_breakpoint(params, RAD(40), 2.0)
    m = model_yaw_moment(params, rays, 40, 2.0)
    assert res.best_ray_m == pytest.approx(rays[np.argmax(m)])
    assert res.best_ray_value == pytest.approx(m.max(), rel=1e-12)
    turn = optimise_breakpoint(params, RAD(40), 2.0, "turn-radius")
    radii = [steady_state(params, (2.0, x, float(alpha_from_theta_end(RAD(40), x, params)))).turn_radius_m
             for x in rays[:6]]
    assert turn.best_ray_m == pytest.approx(rays[int(np.argmin(radii))])
    assert turn.best_ray_value == pytest.approx(min(radii), rel=1e-7)


@pytest.mark.parametrize("fidelity, terms", [("paper", None), ("coupled", CoupledTerms()),
                                             ("coupled", CoupledTerms(lift=False))])
@pytest.mark.parametrize("objective", ["turn-radius", "yaw-rate"])
def test_turning_optimum_against_the_steady_state_solver(params, objective, fidelity, terms):
    res = optimise_breakpoint(params, RAD(40), 2.0, objective, fidelity=fidelity, terms=terms)
    th = RAD(40)

    def steady(x):
        return steady_state(params, (2.0, x, float(alpha_from_theta_end(th, x, params))), fidelity, terms)

    st = steady(res.x_br_m)
    assert (st.u, st.v, st.r) == pytest.approx((res.u_m_s, res.v_m_s, res.r_rad_s), abs=1e-9)
    value = st.turn_radius_m if objective == "turn-radius" else st.r
    assert res.value == pytest.approx(value, rel=1e-9)
    # A local optimum: 1 mm either side is worse, by the independent solver.
    for dx in (-1e-3, 1e-3):
        other = steady(res.x_br_m + dx)
        if objective == "turn-radius":
            assert other.turn_radius_m > res.value
        else:
            assert other.r < res.value
    # Global: no grid point beats it.
    finite = res.grid_values[np.isfinite(res.grid_values)]
    assert (res.value <= finite.min() + 1e-12) if objective == "turn-radius" else (res.value >= finite.max() - 1e-12)


def test_turning_radius_optimum_does_not_depend_on_f(params):
    # All forces scale with V_wave^2: velocities scale with f, the radius does not.
    a = optimise_breakpoint(params, RAD(40), 1.0, "turn-radius")
    b = optimise_breakpoint(params, RAD(40), 3.0, "turn-radius")
    assert a.x_br_m == pytest.approx(b.x_br_m, abs=1e-6) and a.value == pytest.approx(b.value, rel=1e-8)


def simulated_radius(params, a, t_end=150.0, fidelity="paper", terms=None):
    """Radius of the simulated path over the last 60 s of a run from rest (straight for 10 s, then turning)."""
    res = Simulator(params, fidelity, terms).run(np.zeros(6), Schedule((0.0, 10.0), ((a[0], a[1], 0.0), a)), t_end)
    tail = res.t_s > t_end - 60.0
    speed = np.hypot(res.states[tail, 3], res.states[tail, 4])
    return fit_circle(res.states[tail, 0], res.states[tail, 1])[2], speed / np.abs(res.states[tail, 5])


def test_turn_radius_optimum_turns_tighter_than_the_static_optimum_in_the_simulator(params):
    th = RAD(40)
    turn = optimise_breakpoint(params, th, 2.0, "turn-radius")
    static = optimise_breakpoint(params, th, 2.0, "yaw-moment", "hover")
    r_turn, ratio_turn = simulated_radius(params, (2.0, turn.x_br_m, turn.alpha_rad))
    r_static, _ = simulated_radius(params, (2.0, static.x_br_m, static.alpha_rad))
    assert r_turn < r_static
    assert r_static - r_turn > 0.05  # by more than the fit's error: 1.37 m against about 1.55 m
    # The simulated turn has settled to the optimiser's steady turn.
    assert r_turn == pytest.approx(turn.value, rel=5e-3)
    assert np.ptp(ratio_turn) < 1e-3 * turn.value


def test_coupled_turn_radius_optimum_is_the_turn_the_simulator_settles_to(params):
    # The coupled vessel is unstable straight, but a full deflection's turn is stable: flown from rest, the
    # optimiser's breaking point settles onto its steady turn, and it turns tighter than the static optimum.
    th = RAD(40)
    turn = optimise_breakpoint(params, th, 2.0, "turn-radius", fidelity="coupled")
    static = optimise_breakpoint(params, th, 2.0, fidelity="coupled")
    r_turn, ratio = simulated_radius(params, (2.0, turn.x_br_m, turn.alpha_rad), fidelity="coupled")
    r_static, _ = simulated_radius(params, (2.0, static.x_br_m, static.alpha_rad), fidelity="coupled")
    assert r_turn == pytest.approx(turn.value, rel=1e-6) and np.ptp(ratio) < 1e-6 * turn.value
    assert r_static - r_turn > 0.005  # 0.880 m against 0.891 m: a small gain, but far beyond the fit's error


def test_small_deflection_optimum_near_the_endpoint(params):
    # At theta_end = 0.2 deg the optimum, about (2 l_te (h_ref sin theta_end)^2)^(1/3) = 1.65 mm, lies below
    # the first grid point (2.5 mm), next to x_br = 0 where alpha -> 90 deg.
    res = optimise_breakpoint(params, RAD(0.2), 2.0)
    x = np.linspace(1e-7, 0.01, 100001)
    m = model_yaw_moment(params, x, 0.2, 2.0)
    assert 0 < res.x_br_m < res.grid_x_br_m[0]
    assert res.x_br_m == pytest.approx(x[np.argmax(m)], abs=2e-7)
    assert res.value >= m.max() - 1e-15


def test_yaw_moment_map_is_the_pointwise_moment(params):
    x = np.linspace(0, params.l_fin_m, 7)
    th = np.radians([5, 30, 60])
    mp = yaw_moment_map(params, x, th, f_hz=2.0)
    assert mp.m_yaw_nm.shape == (3, 7)
    for i, t in enumerate([5, 30, 60]):
        assert mp.m_yaw_nm[i] == pytest.approx(model_yaw_moment(params, x, t, 2.0), rel=1e-12, abs=1e-15)
    assert np.all(mp.m_yaw_nm[:, 0] == 0) and np.all(np.abs(mp.m_yaw_nm[:, -1]) < 1e-15)  # x_br = 0 and L_fin


@pytest.mark.parametrize("kwargs, fragment", [
    ({"theta_end_rad": RAD(90)}, "(0, 90)"),
    ({"theta_end_rad": 0.0}, "(0, 90)"),
    ({"theta_end_rad": RAD(40), "objective": "turn-radius", "f_hz": 0.0}, "positive"),
    ({"theta_end_rad": RAD(40), "objective": "yaw-rate", "f_hz": -1.0}, "positive"),
    ({"theta_end_rad": RAD(40), "flow": (math.nan, 0.0)}, "finite"),
    ({"theta_end_rad": RAD(40), "objective": "drag"}, "unknown objective"),
    ({"theta_end_rad": RAD(40), "objective": "turn-radius", "flow": "cruise"}, "yaw-moment objective only"),
])
def test_library_rejects_bad_requests(params, kwargs, fragment):
    with pytest.raises(UserError) as exc:
        optimise_breakpoint(params, **kwargs)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_cli_json_keys_and_answer(tmp_path):
    out = tmp_path / "bp.json"
    proc = run_module("kbctrl.breakpoint", "--theta-end", "40", "--objective", "turn-radius", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    for key in ("xbr_opt_m", "xbr_opt_frac", "objective", "value", "best_ray_frac", "best_ray_value"):
        assert key in data
    assert data["objective"] == "turn-radius" and data["best_ray_frac"] == pytest.approx(1 / 15)
    assert data["xbr_opt_frac"] == pytest.approx(data["xbr_opt_m"] / 0.3)
    assert "ray 1" in proc.stdout and "yaw rate" in proc.stdout


@pytest.mark.parametrize("args, fragment", [
    (["--theta-end", "95"], "(0, 90)"),
    (["--theta-end", "-10"], "(0, 90)"),
    (["--theta-end", "40", "--objective", "turn-radius", "--f", "0"], "positive"),
    (["--theta-end", "40", "--surge", "nan"], "finite"),
    (["--theta-end", "40", "--objective", "fastest"], "invalid choice"),
    (["--theta-end", "40", "--objective", "turn-radius", "--cruise"], "yaw-moment objective only"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, args, fragment):
    out = tmp_path / "bp.json"
    proc = run_module("kbctrl.breakpoint", *args, "--json", str(out))
    assert_user_error(proc, fragment)
    assert not out.exists()

