"""The coupled fidelity's hydrodynamics and the current in every fidelity.

Each term against hand computation from docs/model.md or an independent quadrature,
the uniform current as an invariance of the motion through the water, the yaw
added inertia through a hand integration, and the instability against the
linearisation.
"""
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from kbctrl.model.dynamics import NO_TERMS, TERM_NAMES, CoupledTerms, build_model, param_vector
from kbctrl.model.params import load_params
from kbctrl.sim.simulator import Schedule, Simulator

C0 = np.zeros(2)
RHO = 1000.0
# The default vessel, by hand.
M, I_Z = 2.6, 0.0475
M_U, M_V = 0.065 * M, 0.885 * M
L_HULL, W_HULL, H_HULL, L_FIN, H_FIN, L_TE = 0.462, 0.077, 0.125, 0.300, 0.070, 0.150
N_RDOT = 0.676 * M * ((L_HULL / 2) ** 2 + W_HULL * H_HULL / 4) / 5   # Lamb's k' x the spheroid's fluid inertia
INERTIA = I_Z * (1 + 0.4129)   # the config's rounding of I_z + N_rdot
M22_FIN = RHO * math.pi * H_FIN ** 2 / 2                                 # fin on the hull, slender-wing theory


def only(*names: str) -> CoupledTerms:
    return CoupledTerms(**{n: (n in names) for n in TERM_NAMES})


def accel(terms, s, a, pv, c=C0) -> np.ndarray:
    return np.asarray(build_model("coupled", terms).dynamics(s, a, pv, c)).ravel()


@pytest.fixture(scope="module")
def pv(params):
    return param_vector(params)


def test_yaw_added_inertia_is_the_spheroids_fluid_inertia(params):
    # a = L_hull / 2, b = sqrt(W H) / 2: k' m (a^2 + b^2) / 5 = 0.0196 kg m^2 = 0.413 I_z.
    assert N_RDOT == pytest.approx(0.0196, abs=1e-4)
    assert params.a_yaw * params.i_z_kg_m2 == pytest.approx(N_RDOT, rel=1e-3)


# ---- the uniform current: an invariance of the motion through the water ----------------

INVARIANCE_CASES = [("paper", None), ("coupled", NO_TERMS), ("coupled", CoupledTerms()),
                    *[("coupled", only(n)) for n in TERM_NAMES],
                    ("coupled", CoupledTerms(coriolis=False))]


@pytest.mark.parametrize("fidelity,terms", INVARIANCE_CASES,
                         ids=lambda x: x if isinstance(x, str) else (x.key if x else "-"))
def test_uniform_current_leaves_the_motion_through_the_water_unchanged(params, fidelity, terms):
    # Same inputs, same velocity through the water at t = 0: the ground track in the current is
    # the still-water track plus c t, and the heading is identical, to integration accuracy.
    c = np.array([0.06, -0.09])
    a = Schedule((0.0, 4.0, 9.0), ((2.0, 0.04, 0.0), (2.5, 0.04, 0.45), (-1.0, 0.1, -0.2)))
    psi0, nu_r0 = 0.7, np.array([0.12, 0.01, 0.05])
    nu_c0 = np.array([c[0] * math.cos(psi0) + c[1] * math.sin(psi0), -c[0] * math.sin(psi0) + c[1] * math.cos(psi0), 0])
    still = Simulator(params, fidelity, terms).run(np.r_[0, 0, psi0, nu_r0], a, 15.0)
    moving = Simulator(params, fidelity, terms, current=c).run(np.r_[0, 0, psi0, nu_r0 + nu_c0], a, 15.0)
    t = still.t_s
    np.testing.assert_allclose(moving.states[:, 0], still.states[:, 0] + c[0] * t, atol=1e-7)
    np.testing.assert_allclose(moving.states[:, 1], still.states[:, 1] + c[1] * t, atol=1e-7)
    np.testing.assert_allclose(moving.states[:, 2], still.states[:, 2], atol=1e-8)
    assert np.ptp(still.states[:, 2]) > 0.2  # the run really turns


def test_coriolis_off_relative_acceleration_is_the_mass_balance(pv):
    # With C_RB and C_A off: (M_RB + M_A) nu_r' = tau - D(nu_r), whatever the heading and current.
    s = np.array([1.0, 2.0, 0.9, 0.15, 0.03, 0.2])
    c = np.array([0.05, 0.08])
    terms = CoupledTerms(coriolis=False)
    d_c, d_0 = accel(terms, s, [2, 0.05, 0.3], pv, c), None
    psi, r = s[2], s[5]
    u_c, v_c = c[0] * math.cos(psi) + c[1] * math.sin(psi), -c[0] * math.sin(psi) + c[1] * math.cos(psi)
    s_r = s.copy()
    s_r[3:5] -= (u_c, v_c)
    d_0 = accel(terms, s_r, [2, 0.05, 0.3], pv)  # the same velocity through the water in still water
    np.testing.assert_allclose(d_c[3:] - [r * v_c, -r * u_c, 0], d_0[3:], rtol=1e-12, atol=1e-15)


# ---- cross-flow drag by strips --------------------------------------------------------

def strip_integral(v: float, r: float) -> tuple[float, float]:
    """-1/2 rho int C H w|w| (1, x) dx over hull and fin, by adaptive quadrature."""
    def w(x: float) -> float:
        return v + x * r

    y = n = 0.0
    for lo, hi, cd_h in ((-L_HULL / 2, L_HULL / 2, 0.86 * H_HULL), (-L_TE, L_FIN - L_TE, 1.0 * H_FIN)):
        kink = [-v / r] if r != 0 and lo < -v / r < hi else None
        y += -0.5 * RHO * cd_h * quad(lambda x: w(x) * abs(w(x)), lo, hi, points=kink)[0]
        n += -0.5 * RHO * cd_h * quad(lambda x: x * w(x) * abs(w(x)), lo, hi, points=kink)[0]
    return y, n


@pytest.mark.parametrize("v,r", [(0.05, 0.0), (-0.03, 0.0), (0.0, 0.4), (0.0, -0.25),
                                 (0.02, 0.3), (-0.04, 0.15), (0.03, -0.5), (0.1, 0.05)])
def test_crossflow_equals_the_strip_integral(pv, v, r):
    # At u = 0 and f = 0 the fin gives no sway force or moment, so only the cross-flow acts.
    d = accel(only("crossflow"), [0, 0, 0, 0, v, r], [0, 0.05, 0], pv)
    y, n = strip_integral(v, r)
    assert d[4] * (M + M_V) == pytest.approx(y, rel=2e-3, abs=1e-9)
    assert d[5] * INERTIA == pytest.approx(n, rel=2e-3, abs=1e-9)


def test_crossflow_in_pure_sway_and_yaw_is_the_papers_drag(pv):
    y_vv = 0.5 * RHO * 0.86 * H_HULL * L_HULL + 0.5 * RHO * 1.0 * H_FIN * L_FIN
    n_rr = 0.5 * RHO * 0.86 * H_HULL * L_HULL ** 4 / 32
    n_rr_fin = 0.5 * RHO * 1.0 * H_FIN * L_FIN ** 4 / 32       # the fin's own yaw damping, new here
    d = accel(only("crossflow"), [0, 0, 0, 0, 0.07, 0], [0, 0, 0], pv)
    assert d[4] * (M + M_V) == pytest.approx(-y_vv * 0.07 ** 2, rel=1e-12)
    d = accel(only("crossflow"), [0, 0, 0, 0, 0, -0.3], [0, 0, 0], pv)
    assert d[5] * INERTIA == pytest.approx((n_rr + n_rr_fin) * 0.3 ** 2, rel=1e-10)


# ---- the fin's slender-body lift ------------------------------------------------------------

@pytest.mark.parametrize("u,v,r", [(0.15, 0.02, 0.0), (0.15, 0.0, 0.2), (0.2, -0.01, 0.1), (-0.1, 0.02, 0.1)])
def test_fin_lift_by_hand(pv, u, v, r):
    # Lift only, on top of the paper's v|v| and r|r| drag; f = 0 and x_br = 0 leave the fin
    # without sway force or moment. The fin is centred on midship (l_te = L_fin / 2), so the
    # upstream edge is at +L_fin/2 forward and -L_fin/2 backing up:
    #   Y = -m22 |u| w(x_downstream),  N = -m22 (|u| x_upstream v + |u| r L_fin^2 / 4).
    y_vv = 0.5 * RHO * 0.86 * H_HULL * L_HULL + 0.5 * RHO * H_FIN * L_FIN
    n_rr = 0.5 * RHO * 0.86 * H_HULL * L_HULL ** 4 / 32
    x_up = math.copysign(L_FIN / 2, u)
    y = -M22_FIN * abs(u) * (v - x_up * r)
    n = -M22_FIN * (abs(u) * x_up * v + abs(u) * r * L_FIN ** 2 / 4)
    d = accel(only("lift"), [0, 0, 0, u, v, r], [0, 0, 0], pv)
    assert d[4] * (M + M_V) == pytest.approx(y - y_vv * v * abs(v), rel=1e-10, abs=1e-15)
    assert d[5] * INERTIA == pytest.approx(n - n_rr * r * abs(r), rel=1e-10, abs=1e-15)


def test_fin_lift_is_linear_in_speed_and_fore_aft_symmetric(pv):
    # Lift alone (no drag): force ~ u; mirrored fore-aft (u, v, r) -> (-u, v, -r), Y stays, N flips.
    lift = build_model("coupled", only("lift")).dynamics
    base = np.asarray(lift([0, 0, 0, 0.1, 0.0, 0.0], [0, 0, 0], pv, C0)).ravel()  # the hull drag in surge only

    def sway_yaw(u, v, r):
        d = np.asarray(lift([0, 0, 0, u, v, r], [0, 0, 0], pv, C0)).ravel()
        d0 = np.asarray(build_model("coupled", NO_TERMS).dynamics([0, 0, 0, u, v, r], [0, 0, 0], pv, C0)).ravel()
        return (d - d0)[4:]
    assert base[4:] == pytest.approx([0, 0])
    np.testing.assert_allclose(sway_yaw(0.2, 0.01, 0.05), 2 * sway_yaw(0.1, 0.01, 0.05), rtol=1e-12)
    fwd, back = sway_yaw(0.12, 0.02, 0.08), sway_yaw(-0.12, 0.02, -0.08)
    assert back[0] == pytest.approx(fwd[0], rel=1e-12) and back[1] == pytest.approx(-fwd[1], rel=1e-12)
    # Swimming forward with sideslip to starboard, the fin's lift turns the bow away (to port).
    assert fwd[1] < 0 and sway_yaw(0.12, 0.02, 0.0)[1] < 0


# ---- the trailing segment's own line of action and inflow ----------------------------

def test_segment_moment_acts_along_the_segment_through_the_break_point(pv):
    # Hovering: F2 = k x_br V^2, M = F2 sin(alpha) (l_te - x_br); zero with the break at midship.
    k = 0.5 * 0.5 * RHO * 2 * H_FIN * 0.5
    for x_br, alpha in ((0.04, 0.5), (0.1, 0.2), (L_TE, 0.15), (0.25, -0.05)):
        tau = np.asarray(build_model("coupled", only("segment")).forces([0] * 6, [2, x_br, alpha], pv, C0)[0]).ravel()
        f2 = k * x_br * 0.3 ** 2
        assert tau[2] == pytest.approx(f2 * math.sin(alpha) * (L_TE - x_br), abs=1e-15)
        paper = np.asarray(build_model().forces([0] * 6, [2, x_br, alpha], pv, C0)[0]).ravel()
        assert paper[2] == pytest.approx(f2 * math.sin(alpha) * (L_TE - x_br / 2), abs=1e-15)


def test_segment_inflow_includes_the_yaw_rate(pv):
    # The segment's midpoint, at x = -(l_te - x_br/2), moves sideways at v - r (l_te - x_br/2).
    u, v, r, x_br, alpha = 0.1, 0.01, 0.3, 0.06, 0.3
    _, _, f2 = build_model("coupled", only("segment")).forces([0, 0, 0, u, v, r], [2, x_br, alpha], pv, C0)
    w2 = 0.3 - (u * math.cos(alpha) - (v - r * (L_TE - x_br / 2)) * math.sin(alpha))
    assert float(f2) == pytest.approx(17.5 * x_br * w2 * abs(w2), rel=1e-12)


# ---- what the coupled fidelity does ---------------------------------------------------------

def test_all_terms_mirror_symmetric(pv):
    # alpha -> -alpha mirrors the vessel: (y, psi, v, r) flip sign, the rest stays.
    full = build_model("coupled").dynamics
    flip = np.array([1, -1, -1, 1, -1, -1])
    rng = np.random.default_rng(3)
    for _ in range(20):
        s = rng.normal(size=6) * [1, 1, 1, 0.15, 0.03, 0.3]
        a = np.array([rng.uniform(-3, 3), rng.uniform(0, 0.3), rng.uniform(-0.6, 0.6)])
        d = np.asarray(full(s, a, pv, C0)).ravel()
        dm = np.asarray(full(flip * s, a * [1, 1, -1], pv, C0)).ravel()
        np.testing.assert_allclose(dm, flip * d, rtol=1e-10, atol=1e-14)


def test_straight_cruise_is_unstable_at_the_rate_of_the_linearisation(params, pv):
    # The positive sway-yaw eigenvalue of the exact Jacobian at straight cruise, and the growth
    # of a small yaw-rate nudge in the nonlinear simulation, two ways to the same number.
    from kbctrl.sim.steady import steady_state
    model = build_model("coupled")
    u0 = steady_state(params, (2.0, 0.04, 0.0), "coupled").u
    s, a = ca.SX.sym("s", 6), ca.SX.sym("a", 3)
    jac = ca.Function("j", [s, a], [ca.jacobian(model.dynamics(s, a, pv, C0), s)])
    lam = np.linalg.eigvals(np.asarray(jac([0, 0, 0, u0, 0, 0], [2, 0.04, 0]))[3:, 3:])
    growth = max(lam.real)
    assert growth == pytest.approx(0.263, abs=2e-3)        # at 2 Hz: the figure docs/model.md states
    res = Simulator(params, "coupled").run([0, 0, 0, u0, 0, 1e-6], Schedule.constant((2.0, 0.04, 0.0)), 25.0)
    r = res.states[:, 5]
    k1, k2 = int(10 / res.dt_s), int(20 / res.dt_s)
    assert math.log(r[k2] / r[k1]) / 10.0 == pytest.approx(growth, rel=0.01)
    # Rates scale with the speed: every force is quadratic in velocity.
    u1 = steady_state(params, (1.0, 0.04, 0.0), "coupled").u
    lam1 = np.linalg.eigvals(np.asarray(jac([0, 0, 0, u1, 0, 0], [1, 0.04, 0]))[3:, 3:])
    assert max(lam1.real) == pytest.approx(growth / 2, rel=1e-3)


def test_fin_straight_nudge_settles_into_a_spiral_either_way(params):
    from kbctrl.sim.steady import steady_state
    u0 = steady_state(params, (2.0, 0.04, 0.0), "coupled").u
    sim = Simulator(params, "coupled")
    ends = [sim.run([0, 0, 0, u0, 0, nudge], Schedule.constant((2.0, 0.04, 0.0)), 120.0).states[-1]
            for nudge in (0.01, -0.01)]
    (_, _, _, u, v, r), (_, _, _, um, vm, rm) = ends
    assert r > 0.1 and (um, vm, rm) == pytest.approx((u, -v, -r), rel=1e-6)
    radius = math.hypot(u, v) / r
    assert radius == pytest.approx(1.117, abs=0.01)   # 2.4 hull lengths (the old coupled model: 0.31 m)


def test_opposite_deflection_pulls_the_vessel_out_of_a_spiral(params):
    from kbctrl.model.fin import alpha_max
    spiral = [0, 0, 0, 0.1633, -0.0159, 0.1469]
    schedule = Schedule.constant((2.0, 0.04, -float(alpha_max(0.04, params))))
    res = Simulator(params, "coupled").run(spiral, schedule, 60.0)
    assert res.states[-1, 5] < -0.1


# ---- the paper fidelity's turn with the corrected inertia ---------------------------------------

def test_paper_turn_yaw_rate_two_seconds_after_deflection_by_hand(params):
    # Straight cruise, then the trailing segment deflects at t = 0. Integrate the yaw equation
    # by hand, I_z (1 + a_yaw) r' = M_yaw - N_rr |r| r, with N_rdot from the spheroid and N_rr
    # from the hull's strip integral, on the fin moment the simulator logs.
    from kbctrl.sim.steady import steady_state
    u0 = steady_state(params, (2.0, 0.04, 0.0)).u
    res = Simulator(params).run([0, 0, 0, u0, 0, 0], Schedule.constant((2.0, 0.04, 0.5)), 2.0)
    n_rr = 0.5 * RHO * 0.86 * H_HULL * L_HULL ** 4 / 32
    inertia = I_Z + N_RDOT
    moment, dt = res.tau[:, 2], res.dt_s
    r = 0.0
    for k in range(len(res.t_s) - 1):   # Heun on the logged moment, dt = 0.01 s
        r_pred = r + dt * (moment[k] - n_rr * r * abs(r)) / inertia
        r += dt / 2 * ((moment[k] - n_rr * r * abs(r)) + (moment[k + 1] - n_rr * r_pred * abs(r_pred))) / inertia
    assert res.states[-1, 5] == pytest.approx(r, rel=0.01)
    # ... and the old inertia, k' I_z, would miss by far more than that.
    assert abs(res.states[-1, 5] * (I_Z * 1.676) / inertia - res.states[-1, 5]) > 0.1 * res.states[-1, 5]
    assert res.states[1, 5] == pytest.approx(moment[0] * dt / inertia, rel=1e-3)


# ---- measured coefficient tables -----------------------------------------------------------------

TABLE_CONFIG = """
c_d_surge: {value: 0.86, unit: "-", source: test, table: {re: [2.0e4, 5.0e4, 1.0e5, 3.5e5], c_d: [0.8, 0.7, 0.6, 0.5]}}
c_t: {value: 0.5, unit: "-", source: test,
      table: {v_wave_per_l_fin: [0.25, 0.5, 1.0, 2.0], c_t: [0.45, 0.44, 0.42, 0.30]}}
"""


@pytest.fixture(scope="module")
def tabled(tmp_path_factory):
    import yaml

    from kbctrl.model.config import read_yaml
    base = read_yaml(load_params().source)
    extra = tmp_path_factory.mktemp("extra") / "tables.yaml"
    extra.write_text(TABLE_CONFIG)
    base.update(read_yaml(extra))      # 2.0e4 reads as a number (YAML 1.2 floats)
    path = tmp_path_factory.mktemp("cfg") / "tabled.yaml"
    path.write_text(yaml.safe_dump(base))
    return load_params(path)


K_BRAKE = 0.5 * 0.45 * RHO * 2 * H_FIN * 0.5   # f = 0: the fin brakes with C_t held at the table's first point


def test_tables_pass_through_their_points_and_hold_outside(tabled):
    # u' m (1 + a_surge) = -(1/2 rho C_D(Re) A u^2) - k L_fin u^2 at f = 0 (the still fin brakes).
    from kbctrl.model.dynamics import model_for
    model, pv = model_for(tabled), param_vector(tabled)
    area = math.pi * H_HULL * W_HULL / 4
    for re, cd in [(2.0e4, 0.8), (1.0e5, 0.6), (3.5e5, 0.5), (1.0e6, 0.5), (1.0e3, 0.8)]:
        u = re * 1e-6 / L_HULL
        d = float(model.dynamics([0, 0, 0, u, 0, 0], [0, 0, 0], pv, C0)[3])
        assert d * M * 1.065 == pytest.approx(-(0.5 * RHO * cd * area + K_BRAKE * L_FIN) * u * u, rel=1e-9)
    # Without tables the constants hold: the default config is unchanged.
    plain = build_model()
    d = float(plain.dynamics([0, 0, 0, 0.2, 0, 0], [0, 0, 0], param_vector(load_params()), C0)[3])
    assert d * M * 1.065 == pytest.approx(-(0.5 * RHO * 0.86 * area + 17.5 * L_FIN) * 0.04, rel=1e-12)


def test_tables_are_smooth_and_monotone_between_points(tabled):
    from kbctrl.model.dynamics import model_for
    model, pv = model_for(tabled), param_vector(tabled)
    s, a = ca.SX.sym("s", 6), ca.SX.sym("a", 3)
    acc = model.dynamics(s, a, pv, C0)[3]
    f_acc = ca.Function("acc", [s, a], [acc, ca.jacobian(acc, s)])
    # Thrust at hover against f: C_t(V/L_fin) never leaves the measured range, so
    # F / (k0 L_fin V^2) stays within [0.30, 0.45] / 0.5 and decreases with V.
    ratios = []
    for f in np.linspace(0.3, 5.0, 60):
        v = f * 0.15
        ratios.append(float(f_acc([0] * 6, [f, 0, 0])[0]) * M * 1.065 / (17.5 * L_FIN * v * v))
    assert min(ratios) >= 0.30 / 0.5 - 1e-9 and max(ratios) <= 0.45 / 0.5 + 1e-9
    assert all(b <= a + 1e-12 for a, b in zip(ratios, ratios[1:]))
    # The exact derivative agrees with a central difference through a table knot (C1).
    u = 1.0e5 * 1e-6 / L_HULL
    g = float(f_acc([0, 0, 0, u, 0, 0], [0, 0, 0])[1][3])
    h = 1e-6
    a0 = [0, 0, 0]
    fd = (float(f_acc([0, 0, 0, u + h, 0, 0], a0)[0]) - float(f_acc([0, 0, 0, u - h, 0, 0], a0)[0])) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)


def test_a_table_scales_with_its_parameter(tabled):
    # A perturbed plant (c_d_surge x 1.2 in p) scales the whole table: the hull drag grows by 20 %.
    from kbctrl.model.dynamics import P_FIELDS, model_for
    model, pv = model_for(tabled), param_vector(tabled)
    pv2 = pv.copy()
    pv2[P_FIELDS.index("c_d_surge")] *= 1.2
    u = 0.2
    d1 = float(model.dynamics([0, 0, 0, u, 0, 0], [0, 0, 0], pv, C0)[3]) * M * 1.065
    d2 = float(model.dynamics([0, 0, 0, u, 0, 0], [0, 0, 0], pv2, C0)[3]) * M * 1.065
    hull = -d1 - K_BRAKE * L_FIN * u * u
    assert d2 == pytest.approx(-1.2 * hull - K_BRAKE * L_FIN * u * u, rel=1e-12)
    assert 0.6 < hull / (0.5 * RHO * (math.pi * H_HULL * W_HULL / 4) * u * u) < 0.7   # Re = 9.2e4
