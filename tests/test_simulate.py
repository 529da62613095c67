"""The simulator: RK4 against CVODES, the paper's Fig. 8 orderings, controllers, energy and files."""
import json
import math

import numpy as np
import pytest

from kbctrl.model.fin import alpha_from_theta_end
from kbctrl.model.geometry import fit_circle, ssa
from kbctrl.sim import steady
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import min_turn_radius, steady_state, tightest_turn, turn_in_distance_m, velocity_poles


@pytest.fixture(scope="module")
def sim(params):
    return Simulator(params)


def turn_input(params, frac, theta_deg, f=2.0):
    x_br = frac * params.l_fin_m
    return (f, x_br, float(alpha_from_theta_end(math.radians(theta_deg), x_br, params)))


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_rk4_agrees_with_cvodes(params, fidelity):
    sim = Simulator(params, fidelity=fidelity, current=(0.02, 0.03))
    a = turn_input(params, 2 / 15, 40)
    sched = Schedule((0.0, 10.0, 25.0), ((2.0, a[1], 0.0), a, (1.0, 0.1, -0.2)))
    rk4 = sim.run(np.zeros(6), sched, 40.0)
    ref = sim.run_cvodes(np.zeros(6), sched, 40.0)
    # RK4's global error at h = 0.01 s is far below a millimetre here.
    assert np.abs(rk4.states - ref.states).max() < 1e-6
    assert abs(rk4.states[-1, 0]) > 0.5  # the run went somewhere


def test_schedule_switches_at_the_stated_time(sim, params):
    a = turn_input(params, 2 / 15, 40)
    res = sim.run(np.zeros(6), Schedule((0.0, 10.0), ((2.0, a[1], 0.0), a)), 12.0)
    k = int(round(10.0 / 0.01))
    assert np.all(res.inputs[:k, 2] == 0) and np.all(res.inputs[k:, 2] == a[2])
    assert np.all(res.states[: k + 1, 5] == 0) and res.states[k + 1, 5] > 0


def test_turning_radius_independent_of_frequency(params):
    # The paper model is homogeneous: all forces scale with V_wave^2, so velocities scale
    # with V_wave and the turning radius does not depend on f.
    radii = [steady_state(params, turn_input(params, 2 / 15, 40, f)).turn_radius_m for f in (0.5, 1.5, 3.0)]
    assert radii[0] == pytest.approx(radii[1], rel=1e-8) and radii[1] == pytest.approx(radii[2], rel=1e-8)


def simulated_radius(sim, a, t_end=150.0):
    res = sim.run(np.zeros(6), Schedule((0.0, 10.0), ((a[0], a[1], 0.0), a)), t_end)
    tail = res.t_s > t_end - 60.0
    return fit_circle(res.states[tail, 0], res.states[tail, 1])[2]


def test_fig8_orderings_through_the_simulator(sim, params):
    # At theta_end = 40 deg: smaller x_br, smaller circle.
    r_xbr = [simulated_radius(sim, turn_input(params, k / 15, 40)) for k in (1, 2, 3)]
    assert r_xbr[0] < r_xbr[1] < r_xbr[2]
    # At x_br = 6.7 % L_fin: larger theta_end, smaller circle.
    assert simulated_radius(sim, turn_input(params, 1 / 15, 45)) < r_xbr[0]
    # The circle fitted to the path agrees with the steady-state solver.
    ss = steady_state(params, turn_input(params, 1 / 15, 40))
    assert r_xbr[0] == pytest.approx(ss.turn_radius_m, rel=2e-3)


def test_mirror_turn(sim, params):
    a = turn_input(params, 2 / 15, 40)
    right = sim.run(np.zeros(6), Schedule.constant(a), 30.0)
    left = sim.run(np.zeros(6), Schedule.constant((a[0], a[1], -a[2])), 30.0)
    np.testing.assert_allclose(left.states[:, [0, 3]], right.states[:, [0, 3]], atol=1e-12)
    np.testing.assert_allclose(left.states[:, [1, 2, 4, 5]], -right.states[:, [1, 2, 4, 5]], atol=1e-12)


class HeadingHold:
    """A PD heading controller, only to exercise the callback path."""

    dt_s = 0.1

    def __init__(self, params, psi_ref):
        self.x_br = 2 * params.ray_spacing_m
        self.psi_ref = psi_ref
        self.calls = []

    def __call__(self, t, s):
        self.calls.append(t)
        alpha = float(np.clip(2.0 * ssa(self.psi_ref - s[2]) - 6.0 * s[5], -0.5, 0.5))
        return (2.0, self.x_br, alpha)


def test_controller_callback_is_sampled_and_held(sim, params):
    ctrl = HeadingHold(params, math.radians(30))
    res = sim.run(np.zeros(6), ctrl, 40.0)
    assert len(ctrl.calls) == 400 and ctrl.calls[1] == pytest.approx(0.1)
    # zero-order hold: the input changes only at controller samples
    changes = np.flatnonzero(np.diff(res.inputs[:-1, 2]) != 0) + 1
    assert np.all(changes % 10 == 0)
    assert ssa(res.states[-1, 2] - math.radians(30)) == pytest.approx(0, abs=math.radians(3))


def test_stop_predicate_ends_the_run(sim, params):
    res = sim.run(np.zeros(6), HeadingHold(params, 0.0), 60.0, stop=lambda t, s: s[0] > 1.0)
    assert 1.0 < res.states[-1, 0] < 1.1 and res.t_s[-1] < 60.0
    assert len(res.t_s) == len(res.states) == len(res.inputs)


def test_energy_from_the_power_table(sim):
    res = sim.run(np.zeros(6), Schedule((0.0, 10.0), ((1.0, 0.0, 0.0), (2.0, 0.0, 0.0))), 30.0)
    assert res.energy_j[-1] == pytest.approx(10 * 0.472 + 20 * 1.229)


def test_bad_inputs_raise(sim, params):
    with pytest.raises(ValueError, match="x_br"):
        sim.run(np.zeros(6), Schedule.constant((2.0, params.l_fin_m * 1.1, 0.0)), 1.0)
    with pytest.raises(ValueError, match="finite"):
        sim.run(np.zeros(6), Schedule.constant((float("nan"), 0.0, 0.0)), 1.0)
    with pytest.raises(ValueError, match="multiple"):
        ctrl = HeadingHold(params, 0.0)
        ctrl.dt_s = 0.015
        sim.run(np.zeros(6), ctrl, 1.0)


def test_result_files(sim, tmp_path):
    res = sim.run(np.zeros(6), Schedule.constant((2.0, 0.04, 0.3)), 5.0)
    res.to_csv(tmp_path / "run.csv")
    res.to_json(tmp_path / "run.json")
    table = np.genfromtxt(tmp_path / "run.csv", delimiter=",", names=True)
    assert table.shape == (501,) and table["t_s"][-1] == pytest.approx(5.0)
    np.testing.assert_allclose(table["r_rad_s"], res.states[:, 5], rtol=1e-9)
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["final"]["u"] == pytest.approx(res.states[-1, 3])
    assert summary["n_steps"] == 500


def test_turn_in_distance_from_the_simulated_track(params):
    # The distance the vessel sails into its tightest turn before the yaw rate is 1 - 1/e of the
    # turn's, against the same run through the Simulator: the path length of its track.
    radius, a = tightest_turn(params)
    assert radius == pytest.approx(min_turn_radius(params), rel=1e-12)
    d = turn_in_distance_m(params)
    u0 = steady_state(params, (a[0], a[1], 0.0)).u
    r_steady = steady_state(params, a).r
    res = Simulator(params).run(np.array([0.0, 0.0, 0.0, u0, 0.0, 0.0]), Schedule((0.0,), (a,)), 60.0)
    r_abs, target = np.abs(res.states[:, 5]), (1.0 - math.exp(-1.0)) * abs(r_steady)
    k = int(np.argmax(r_abs >= target))
    assert k > 0
    track = np.r_[0.0, np.cumsum(np.hypot(*np.diff(res.states[: k + 1, :2], axis=0).T))]
    share = (target - r_abs[k - 1]) / (r_abs[k] - r_abs[k - 1])
    assert d == pytest.approx(track[k - 1] + share * (track[k] - track[k - 1]), rel=1e-4)
    # shorter than the quarter circle the turn would have swept by then, and well under the radius
    assert 0.2 * radius < d < 0.5 * math.pi * radius


def test_turn_in_distance_scales_with_the_yaw_inertia_not_the_wave(params):
    # Every force scales with V_wave^2: a vessel whose wave is slower (f_max 2 Hz, not 3) turns in
    # over the same distance; more yaw inertia (or mass) makes it longer.
    d = turn_in_distance_m(params)
    assert turn_in_distance_m(params.replace(f_max_hz=2.0)) == pytest.approx(d, rel=1e-4)
    heavier = turn_in_distance_m(params.replace(m_kg=3.6, i_z_kg_m2=0.07))
    assert heavier > 1.3 * d
    assert min_turn_radius(params.replace(m_kg=3.6, i_z_kg_m2=0.07)) == pytest.approx(min_turn_radius(params), rel=1e-6)


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_yaw_reversal_from_the_simulated_run_and_its_scaling_with_f(params, fidelity):
    # From the tightest steady turn, the trailing segment deflected as far the other way: the time
    # the yaw rate takes through zero, against the same run through the Simulator; times scale
    # with 1/f (every force with V_wave^2), and the coupled fidelity's yaw, which runs on, takes
    # over twice as long as the paper model's.
    _, (f, x_br, alpha) = tightest_turn(params, fidelity=fidelity)
    turn = steady_state(params, (f, x_br, alpha), fidelity)
    t_rev = steady.yaw_reversal_s(params, fidelity=fidelity)
    res = Simulator(params, fidelity).run(np.array([0.0, 0.0, 0.0, turn.u, turn.v, turn.r]),
                                          Schedule((0.0,), ((f, x_br, -alpha),)), 60.0)
    r = res.states[:, 5]
    k = int(np.argmax(np.sign(r) != np.sign(turn.r)))
    assert k > 0
    t_sim = res.t_s[k - 1] + (res.t_s[k] - res.t_s[k - 1]) * r[k - 1] / (r[k - 1] - r[k])
    assert t_rev == pytest.approx(t_sim, rel=1e-6)
    assert steady.yaw_reversal_s(params, 1.5, fidelity=fidelity) == pytest.approx(t_rev * f / 1.5, rel=1e-12)
    if fidelity == "coupled":
        assert t_rev > 2.0 * steady.yaw_reversal_s(params, fidelity="paper")


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_velocity_poles_of_the_straight_run_against_the_linearisation(params, fidelity):
    # The velocity block of the exact Jacobian (kbctrl.design) has the same eigenvalues; they scale
    # with f (every rate scales with V_wave). The paper model's sway and yaw are neutral there
    # (quadratic drag, zero slope); the coupled one has an unstable pole, the Munk moment's.
    from kbctrl.design.linearize import linearize, trim_straight
    poles = velocity_poles(params, steady_state(params, (2.0, 0.04, 0.0), fidelity), fidelity)
    lin = linearize(params, trim_straight(params, 2.0, 0.04, fidelity), fidelity, damping="none")
    np.testing.assert_allclose(poles, np.sort_complex(np.linalg.eigvals(lin.A[3:, 3:])), atol=1e-9)
    at_1hz = velocity_poles(params, steady_state(params, (1.0, 0.04, 0.0), fidelity), fidelity)
    np.testing.assert_allclose(poles, 2.0 * at_1hz, rtol=1e-9, atol=1e-12)
    assert poles[0].real < -0.5
    if fidelity == "paper":
        np.testing.assert_allclose(poles[1:], 0.0, atol=1e-12)
    else:
        assert poles[-1].real > 0.2
