"""Trim and linearisation: exact Jacobians against finite differences, equilibria, closed forms."""
import math

import numpy as np
import pytest
import scipy.linalg

from kbctrl.design.linearize import I_R, I_V, describing_function, linearize, trim_straight, trim_turn
from kbctrl.design.servo import plant
from kbctrl.errors import UserError
from kbctrl.model.dynamics import INPUT_NAMES, STATE_NAMES, build_model, param_vector
from kbctrl.model.geometry import ssa
from kbctrl.model.params import load_params

P = load_params()
X_BR0 = 0.133 * P.l_fin_m


def _dyn(s, a, fidelity="paper"):
    model = build_model(fidelity)
    return np.asarray(model.dynamics(s, a, param_vector(P), np.zeros(2))).ravel()


def _central_differences(trim, fidelity="paper", h=1e-8):
    # The quadratic drag v|v| has a second-derivative jump at v = 0, where central
    # differences err by Y_vv h / m' (~1e-7 here): h is small for that reason.
    A = np.empty((6, 6))
    B = np.empty((6, 3))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        A[:, j] = (_dyn(trim.s + e, trim.a, fidelity) - _dyn(trim.s - e, trim.a, fidelity)) / (2 * h)
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        B[:, j] = (_dyn(trim.s, trim.a + e, fidelity) - _dyn(trim.s, trim.a - e, fidelity)) / (2 * h)
    return A, B


@pytest.mark.parametrize("f0", [0.5, 2.0, 3.0])
def test_jacobians_match_central_differences_at_straight_trim(f0):
    trim = trim_straight(P, f0, X_BR0)
    lin = linearize(P, trim)
    A_fd, B_fd = _central_differences(trim)
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_jacobians_match_central_differences_at_a_turn(fidelity):
    trim = trim_turn(P, 2.0, X_BR0, math.radians(20), fidelity=fidelity)
    lin = linearize(P, trim, fidelity=fidelity, damping="none")
    A_fd, B_fd = _central_differences(trim, fidelity)
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-6)
    assert abs(lin.A[I_V, I_V]) > 1e-3  # off straight swimming, the drag has slope


@pytest.mark.parametrize("f0", [0.5, 1.0, 2.0, 3.0])
def test_straight_trim_is_an_equilibrium(f0):
    trim = trim_straight(P, f0, X_BR0)
    s_dot = _dyn(trim.s, trim.a)
    # psi, u, v, r are steady; x grows at u0, y stays.
    assert np.max(np.abs(s_dot[2:])) < 1e-10
    assert s_dot[0] == pytest.approx(trim.u0_m_s)
    assert s_dot[1] == 0.0
    assert 0 < trim.u0_m_s < f0 * P.wavelength_m  # thrust needs the wave faster than the vessel


def test_turn_trim_velocities_are_steady():
    trim = trim_turn(P, 2.0, X_BR0, math.radians(25))
    s_dot = _dyn(trim.s, trim.a)
    assert np.max(np.abs(s_dot[3:])) < 1e-9
    assert s_dot[2] == pytest.approx(trim.s[5]) and trim.s[5] > 0  # alpha > 0 turns to starboard


def test_straight_trim_has_no_sway_or_yaw_damping_and_yaw_authority_by_hand():
    """docs/model.md: zero slope of the quadratic drag at v = r = 0; B[r, alpha] = F2 (l_te - x_br/2) / I_z'."""
    lin = linearize(P, trim_straight(P, 2.0, X_BR0), damping="none")
    assert lin.A[I_V, I_V] == 0.0 and lin.A[I_R, I_R] == 0.0
    np.testing.assert_array_equal(lin.A_design, lin.A)
    k = float(build_model().coefficients(param_vector(P))[0])
    w = 2.0 * P.wavelength_m - lin.trim.u0_m_s
    f2 = k * X_BR0 * w * w
    expected = f2 * (P.l_te_m - X_BR0 / 2) / (P.i_z_kg_m2 * (1 + P.a_yaw))
    assert lin.B[I_R, 2] == pytest.approx(expected, rel=1e-12)
    assert lin.B[I_V, 2] == pytest.approx(-f2 / (P.m_kg * (1 + P.a_sway)), rel=1e-12)
    # x_br has no first-order effect on surge at alpha = 0: both segments see the same w.
    assert abs(lin.B[3, 1]) < 1e-14


def test_describing_function_damping_matches_closed_form():
    lin = linearize(P, trim_straight(P, 2.0, X_BR0), amplitude_frac=0.5)
    d = lin.damping
    _, _, y_vv, n_rr, _, _ = (float(c) for c in build_model().coefficients(param_vector(P)))
    df = 8 / (3 * math.pi)
    assert d.sway_1_s == pytest.approx(df * y_vv * d.v_amp_m_s / (P.m_kg * (1 + P.a_sway)), rel=1e-10)
    assert d.yaw_1_s == pytest.approx(df * n_rr * d.r_amp_rad_s / (P.i_z_kg_m2 * (1 + P.a_yaw)), rel=1e-10)
    assert d.r_amp_rad_s == pytest.approx(0.5 * abs(d.full_turn["r"]))
    assert lin.A_design[I_R, I_R] == pytest.approx(-d.yaw_1_s)
    np.testing.assert_array_equal(lin.A_design[:3], lin.A[:3])


def test_describing_function_is_linear_in_amplitude_for_quadratic_drag():
    trim = trim_straight(P, 2.0, X_BR0)
    model = build_model()
    n1 = describing_function(model, P, trim, I_R, 0.05)
    n2 = describing_function(model, P, trim, I_R, 0.10)
    assert n1 < 0 and n2 == pytest.approx(2 * n1, rel=1e-10)


def test_statespace_names_and_zoh_discretisation():
    lin = linearize(P, trim_straight(P, 2.0, X_BR0))
    sys = lin.ss()
    assert sys.state_labels == list(STATE_NAMES) and sys.input_labels == list(INPUT_NAMES)
    np.testing.assert_array_equal(lin.ss(design=False).A, lin.A)
    dt = 0.05
    sysd = lin.discrete(dt)
    M = scipy.linalg.expm(np.block([[lin.A_design, lin.B], [np.zeros((3, 9))]]) * dt)
    np.testing.assert_allclose(sysd.A, M[:6, :6], atol=1e-12)
    np.testing.assert_allclose(sysd.B, M[:6, 6:], atol=1e-12)
    assert sysd.dt == dt


@pytest.mark.parametrize("f0, frac", [(2.0, 0.0), (0.3, 0.133), (3.5, 0.133), (2.0, 1.5)])
def test_bad_operating_points_raise_user_error(f0, frac):
    with pytest.raises(UserError):
        trim_straight(P, f0, frac * P.l_fin_m)


def test_turn_beyond_the_coupling_raises():
    with pytest.raises(UserError, match="alpha_max"):
        trim_turn(P, 2.0, X_BR0, math.radians(40))


def test_ssa_wraps_to_the_smallest_signed_angle():
    assert ssa(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert ssa(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert ssa(math.radians(350) - math.radians(10)) == pytest.approx(math.radians(-20))
    np.testing.assert_allclose(ssa(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])


# --- The coupled fidelity -------------------------------------------------------------------


@pytest.mark.parametrize("f0", [0.5, 2.0, 3.0])
def test_coupled_jacobians_match_central_differences_at_straight_trim(f0):
    trim = trim_straight(P, f0, X_BR0, "coupled")
    lin = linearize(P, trim, "coupled", damping="none")
    A_fd, B_fd = _central_differences(trim, "coupled")
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-6)
    # The fin's lift gives linear sway and yaw damping, unlike the paper fidelity (zero there).
    assert lin.A[I_V, I_V] < -1e-3 and lin.A[I_R, I_R] < -1e-3
    assert np.max(np.abs(_dyn(trim.s, trim.a, "coupled")[2:])) < 1e-10  # an equilibrium of the coupled model


def test_coupled_straight_cruise_is_unstable_and_its_pole_scales_with_f0():
    """One positive real pole, from the sway-yaw block's negative determinant, proportional to f0."""
    per_hz = []
    for f0 in (0.5, 1.0, 2.0, 3.0):
        lin = linearize(P, trim_straight(P, f0, X_BR0, "coupled"), "coupled", damping="none")
        poles = lin.open_loop_poles
        np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.linalg.eigvals(lin.A)), atol=1e-12)
        unstable = poles[poles.real > 1e-9]
        assert unstable.size == 1 and abs(unstable[0].imag) < 1e-12
        sway_yaw = lin.A[np.ix_([I_V, I_R], [I_V, I_R])]
        assert np.linalg.det(sway_yaw) < 0  # a saddle: static (divergent) instability
        assert unstable[0].real == pytest.approx(np.max(np.linalg.eigvals(sway_yaw).real), rel=1e-12)
        per_hz.append(unstable[0].real / f0)
    np.testing.assert_allclose(per_hz, per_hz[0], rtol=1e-9)  # every rate scales with the wave speed
    assert per_hz[0] == pytest.approx(0.131, abs=0.001)
    paper = linearize(P, trim_straight(P, 2.0, X_BR0), damping="none")
    assert np.max(paper.open_loop_poles.real) < 1e-12  # the paper fidelity is only marginal


@pytest.mark.parametrize("fidelity, damping", [("paper", "describing_function"), ("coupled", "none")])
def test_plant_at_f0_is_the_plant_at_2_hz_in_scaled_time(fidelity, damping):
    """G_f0(j w) = G_2Hz(j w 2 / f0) for both loops: forces quadratic in velocity, u0 proportional to f0."""
    ref = plant(linearize(P, trim_straight(P, 2.0, X_BR0, fidelity), fidelity, damping=damping))
    for f0 in (0.5, 1.25, 3.0):
        other = plant(linearize(P, trim_straight(P, f0, X_BR0, fidelity), fidelity, damping=damping))
        for w in (0.01, 0.3, 2.0):
            for out, inp in ((0, 1), (1, 0), (3, 1)):  # psi/alpha, u/f, r/alpha
                g1 = complex(other[out, inp](1j * w))
                g2 = complex(ref[out, inp](1j * w * 2.0 / f0))
                # psi/alpha and u/f (u and f both scale with the wave speed) are invariant; r = psi' carries
                # one power of the time scale
                scale = f0 / 2.0 if out == 3 else 1.0
                assert g1 == pytest.approx(scale * g2, rel=1e-7), (f0, w, out, inp)


def test_coupled_describing_function_adds_only_the_cross_flow_by_hand():
    """The coupled model's DF minus its exact slope is the strip cross-flow's quadratic drag:
    Y = -1/2 rho (C_dc H_hull L_hull + C_D,fin H_fin L_fin) v|v| in pure sway and
    N = -1/2 rho (C_dc H_hull L_hull^4 / 32 + C_D,fin H_fin (l_te^4 + x_le^4) / 4) r|r| in pure yaw."""
    trim = trim_straight(P, 2.0, X_BR0, "coupled")
    lin = linearize(P, trim, "coupled", amplitude_frac=0.5)
    d = lin.damping
    rho = P.rho_kg_m3
    y_vv = 0.5 * rho * (P.c_dc * P.h_hull_m * P.l_hull_m + P.c_d_fin * P.h_fin_m * P.l_fin_m)
    x_le = P.l_fin_m - P.l_te_m
    n_rr = 0.5 * rho * (P.c_dc * P.h_hull_m * P.l_hull_m ** 4 / 32
                        + P.c_d_fin * P.h_fin_m * (P.l_te_m ** 4 + x_le ** 4) / 4)
    df = 8 / (3 * math.pi)
    assert d.sway_1_s == pytest.approx(df * y_vv * d.v_amp_m_s / (P.m_kg * (1 + P.a_sway)), rel=1e-6)
    assert d.yaw_1_s == pytest.approx(df * n_rr * d.r_amp_rad_s / (P.i_z_kg_m2 * (1 + P.a_yaw)), rel=1e-6)
    assert d.as_dict()["fidelity"] == "coupled"
    # ... and with it the unstable pole moves towards, but not past, the origin (why the configs use none).
    assert 0 < np.max(np.linalg.eigvals(lin.A_design).real) < np.max(lin.open_loop_poles.real)
