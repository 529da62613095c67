"""The 3-DOF model against hand computation from docs/model.md, closed forms, symmetries and limits."""
import math

import numpy as np
import pytest

from kbctrl.model.dynamics import NO_TERMS, CoupledTerms, build_model, param_vector, power_function
from kbctrl.sim.steady import steady_state

C0 = np.zeros(2)


@pytest.fixture(scope="module")
def pv(params):
    return param_vector(params)


def test_coefficients_by_hand(pv):
    # The formulas of docs/model.md, evaluated by hand with the paper's numbers.
    k_hand = 0.5 * 0.5 * 1000 * (2 * 0.070 * 0.5)                     # 17.5 N s^2/m^3
    x_uu_hand = 0.5 * 1000 * 0.86 * (math.pi * 0.125 * 0.077 / 4)      # 3.2506 kg/m
    y_vv_hand = 0.5 * 1000 * 0.86 * 0.125 * 0.462 + 0.5 * 1000 * 1.0 * 0.070 * 0.300  # 35.3325 kg/m
    n_rr_hand = 0.5 * 1000 * 0.86 * 0.125 * 0.462 ** 4 / 32           # 0.07652 kg m^2
    k, x_uu, y_vv, n_rr, n_rr_fin, m22_fin = (float(v) for v in build_model().coefficients(pv))
    assert k == pytest.approx(17.5) and k == pytest.approx(k_hand)
    assert x_uu == pytest.approx(x_uu_hand) and x_uu == pytest.approx(3.2506, abs=1e-4)
    assert y_vv == pytest.approx(y_vv_hand) and y_vv == pytest.approx(35.3325)
    assert n_rr == pytest.approx(n_rr_hand) and n_rr == pytest.approx(0.076524, rel=1e-4)
    assert n_rr_fin == pytest.approx(0.5 * 1000 * 1.0 * 0.07 * 0.3 ** 4 / 32)
    assert m22_fin == pytest.approx(1000 * math.pi * 0.07 ** 2 / 2)       # 7.697 kg/m


def test_fin_forces_by_hand(pv):
    # u = 0.1, v = 0.02, f = 2 Hz (V = 0.3 m/s), x_br = 0.04 m, alpha = 0.4 rad.
    u, v, f, x_br, alpha = 0.1, 0.02, 2.0, 0.04, 0.4
    tau, f1, f2 = build_model().forces([0, 0, 0, u, v, 0], [f, x_br, alpha], pv, C0)
    w1 = 0.3 - u
    w2 = 0.3 - (u * math.cos(alpha) - v * math.sin(alpha))
    assert float(f1) == pytest.approx(17.5 * (0.3 - x_br) * w1 ** 2)
    assert float(f2) == pytest.approx(17.5 * x_br * w2 ** 2)
    tau = np.asarray(tau).ravel()
    assert tau[0] == pytest.approx(float(f1) + float(f2) * math.cos(alpha))
    assert tau[1] == pytest.approx(-float(f2) * math.sin(alpha))
    assert tau[2] == pytest.approx(float(f2) * math.sin(alpha) * (0.150 - x_br / 2))


@pytest.mark.parametrize("f", [0.5, 1.0, 2.0, 3.0, -1.5])
def test_steady_surge_closed_form(params, f):
    # Quadratic thrust against quadratic drag: u / V_wave = q / (1 + q), q = sqrt(C_t A_e / (C_D A_px)).
    a_e = 2 * params.h_fin_m * math.sin(params.theta_rad) * params.l_fin_m
    a_px = math.pi * params.h_hull_m * params.w_hull_m / 4
    q = math.sqrt(params.c_t * a_e / (params.c_d_surge * a_px))
    v_wave = f * params.wavelength_m
    ss = steady_state(params, (f, 0.06, 0.0))
    assert ss.u == pytest.approx(v_wave * q / (1 + q), rel=1e-10)
    assert ss.v == 0 and ss.r == 0 and ss.turn_radius_m is None


def test_positive_alpha_turns_bow_to_starboard(pv):
    s_dot = np.asarray(build_model().dynamics([0, 0, 0, 0.15, 0, 0], [2.0, 0.04, 0.3], pv, C0)).ravel()
    assert s_dot[5] > 0        # r' > 0: bow to starboard
    assert s_dot[4] < 0        # the fin's sway force pushes to port


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_mirror_symmetry(pv, fidelity):
    # alpha -> -alpha with (y, psi, v, r) -> -(y, psi, v, r) mirrors the derivative.
    dyn = build_model(fidelity).dynamics
    mirror = np.array([1, -1, -1, 1, -1, -1])
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = rng.normal(size=6) * [1, 1, 1, 0.1, 0.05, 0.3]
        a = [rng.uniform(-3, 3), rng.uniform(0, 0.3), rng.uniform(-1, 1)]
        a_m = [a[0], a[1], -a[2]]
        d = np.asarray(dyn(s, a, pv, C0)).ravel()
        d_m = np.asarray(dyn(mirror * s, a_m, pv, C0)).ravel()
        np.testing.assert_allclose(d_m, mirror * d, atol=1e-14)


def test_rest_stays_at_rest(pv):
    for fidelity in ("paper", "coupled"):
        for x_br, alpha in [(0.0, 0.0), (0.04, 0.5), (0.3, -0.2)]:
            d = np.asarray(build_model(fidelity).dynamics(np.zeros(6), [0.0, x_br, alpha], pv, C0)).ravel()
            assert np.all(d == 0)


def test_reversed_wave_gives_negative_thrust(pv):
    tau, f1, f2 = build_model().forces(np.zeros(6), [-2.0, 0.04, 0.0], pv, C0)
    assert float(f1) < 0 and float(f2) < 0 and float(tau[0]) < 0
    # Thrust is w|w|: reversing the wave reverses the force exactly at rest.
    tau_fwd, _, _ = build_model().forces(np.zeros(6), [2.0, 0.04, 0.0], pv, C0)
    assert float(tau[0]) == pytest.approx(-float(tau_fwd[0]))


def test_overspeed_vessel_is_braked_by_the_fin(pv):
    # Faster than the wave: the fin's force opposes the motion.
    tau, _, _ = build_model().forces([0, 0, 0, 0.5, 0, 0], [2.0, 0.0, 0.0], pv, C0)
    assert float(tau[0]) < 0


@pytest.mark.parametrize("axis,index", [("u", 3), ("v", 4), ("r", 5)])
def test_every_drag_term_opposes_its_velocity(pv, axis, index):
    # With the fin still (f = 0, x_br = 0) only drag acts (the fin forces oppose too).
    for sign in (1.0, -1.0):
        s = np.zeros(6)
        s[index] = 0.2 * sign
        d = np.asarray(build_model().dynamics(s, [0.0, 0.0, 0.0], pv, C0)).ravel()
        assert np.sign(d[index]) == -sign
        # and it is quadratic: doubling the velocity quadruples the deceleration
        d2 = np.asarray(build_model().dynamics(2 * s, [0.0, 0.0, 0.0], pv, C0)).ravel()
        assert d2[index] == pytest.approx(4 * d[index])


def test_coupled_with_extra_terms_zeroed_equals_paper(pv):
    paper = build_model("paper").dynamics
    bare = build_model("coupled", NO_TERMS).dynamics
    full = build_model("coupled").dynamics
    rng = np.random.default_rng(7)
    for _ in range(50):
        s = rng.normal(size=6) * [3, 3, 3, 0.2, 0.05, 0.5]
        a = [rng.uniform(-3, 3), rng.uniform(0, 0.3), rng.uniform(-0.9, 0.9)]
        c = rng.normal(size=2) * 0.1
        np.testing.assert_allclose(np.asarray(bare(s, a, pv, c)), np.asarray(paper(s, a, pv, c)),
                                   rtol=1e-12, atol=1e-15)
    # ... and the extra terms are really there when switched on.
    s = np.array([0, 0, 0, 0.15, 0.02, 0.3])
    assert not np.allclose(np.asarray(full(s, [2, 0.04, 0.3], pv, C0)), np.asarray(paper(s, [2, 0.04, 0.3], pv, C0)))


def test_coupled_munk_moment_sign(pv):
    # Only the Coriolis terms: forward speed with sideslip to starboard turns the bow to port
    # (Munk moment (m_v - m_u) u v, destabilising), and the yaw equation holds it exactly;
    # the viscous reduction scales it by k_munk = 0.7.
    u, v = 0.2, 0.05
    m, i_z = 2.6, 0.0475
    n_rdot = 0.676 * m * (0.231 ** 2 + 0.077 * 0.125 / 4) / 5   # Lamb's k' times the spheroid's fluid inertia
    munk = -(0.885 - 0.065) * m * u * v / (i_z + n_rdot)
    for reduction, factor in ((False, 1.0), (True, 0.7)):
        only_c = build_model("coupled", CoupledTerms(True, reduction, False, False, False)).dynamics
        d = np.asarray(only_c([0, 0, 0, u, v, 0], [0, 0, 0], pv, C0)).ravel()
        assert d[5] == pytest.approx(factor * munk, rel=2e-4) and d[5] < 0


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_current_carries_a_still_vessel(params, fidelity):
    # Fin off: the vessel accelerates until it moves with the water (relative velocity -> 0).
    from kbctrl.sim.simulator import Schedule, Simulator
    sim = Simulator(params, fidelity=fidelity, current=(0.05, -0.08))
    res = sim.run(np.zeros(6), Schedule.constant((0.0, 0.0, 0.0)), 600.0)
    psi, u, v = res.states[-1, 2], res.states[-1, 3], res.states[-1, 4]
    north = u * math.cos(psi) - v * math.sin(psi)
    east = u * math.sin(psi) + v * math.cos(psi)
    assert north == pytest.approx(0.05, abs=2e-3) and east == pytest.approx(-0.08, abs=2e-3)


def test_power_function_matches_table(params):
    P = power_function(params)
    assert float(P(0.0)) == 0.0
    for f, w in zip([0.5, 1.0, 3.0], [0.256, 0.472, 2.260]):
        assert float(P(f)) == pytest.approx(w) and float(P(-f)) == pytest.approx(w)
    assert float(P(1.25)) == pytest.approx((0.472 + 0.785) / 2)
    assert float(P(0.25)) == pytest.approx(0.128)


def test_unknown_fidelity():
    with pytest.raises(ValueError, match="unknown fidelity"):
        build_model("exact")


def test_bound_native_call_matches_the_function_and_keeps_its_buffers():
    """BoundNative: the compiled C with buffers kept from call to call gives the Function's values,
    a matrix argument read in column-major order, and returns the same arrays each call."""
    import casadi as ca

    from kbctrl.model.codegen import Native

    x = ca.SX.sym("x", 3)
    M = ca.SX.sym("M", 2, 3)
    fn = ca.Function("kb_test_bound", [x, M], [ca.mtimes(M, x) + ca.sin(x[0]), ca.sumsqr(x) * ca.DM.ones(1, 1)])
    bound = Native(fn).bound()
    rng = np.random.default_rng(3)
    first = None
    for _ in range(3):
        xv, Mv = rng.normal(size=3), rng.normal(size=(2, 3))
        outs = bound(xv, Mv)
        want = [np.asarray(v) for v in fn(xv, Mv)]
        assert np.allclose(outs[0], want[0], atol=1e-14) and np.allclose(outs[1], want[1], atol=1e-14)
        first = first or outs
        assert outs[0] is first[0]   # the same buffer, overwritten
