"""The planning layer: turning limits from the model, Dubins and Reeds-Shepp geometry, paths, the course planner.

Geometry is checked against closed forms worked by hand (NED: x north, y east, a starboard
turn increases psi), against an independent numerical integration of the kinematics, and
against its symmetries; the planner against a brute force over every heading combination.
"""
import math

import numpy as np
import pytest

from kbctrl.errors import UserError
from kbctrl.model.fin import alpha_max, ray_positions
from kbctrl.model.geometry import ssa
from kbctrl.plan.dubins import (
    backing_straight_candidates,
    dubins_candidates,
    dubins_length_m,
    dubins_path,
    reverse_dubins_candidates,
)
from kbctrl.plan.path import Path, Segment
from kbctrl.plan.planner import heading_sets, plan_course
from kbctrl.plan.reeds_shepp import fastest_legs, reeds_shepp_candidates, reeds_shepp_path, shortest_reeds_shepp_m
from kbctrl.plan.turning import TurnLimits, current_radius_m, turn_limits, with_current
from kbctrl.plan.words import KAPPA, WordSet, fastest
from kbctrl.sim.steady import steady_state

R = 1.3
UNIT = TurnLimits(R, R, 1.0, 1.0)          # equal speeds: times are lengths
KNIFEBOT = TurnLimits(R, R, 0.14, 0.084)   # the test tank's speeds
ORIGIN = (0.0, 0.0, 0.0)


def random_poses(n, seed, span=4.0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-span, span, (n, 2)), rng.uniform(-math.pi, math.pi, n)]


def integrate(start, word, lengths, radius, steps=400):
    """RK4 on x' = cos psi, y' = sin psi, psi' = k / R along each signed length (independent of the closed forms)."""
    x = np.array(start, dtype=float)
    for kind, length in zip(word, lengths):
        k, h = KAPPA[kind], length / steps

        def f(p, k=k):
            return np.array([math.cos(p[2]), math.sin(p[2]), k / radius])
        for _ in range(steps):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


# --- turning limits -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_turn_limits_are_the_models_steady_turns(params, fidelity):
    lim = turn_limits(params, u_ref_m_s=0.14, f_min_hz=-1.0, alpha_max_deg=80.0, fidelity=fidelity)
    radii = {}
    for f in (1.0, -1.0):
        radii[f] = [steady_state(params, (f, x, min(float(alpha_max(x, params)), math.radians(80))), fidelity)
                    .turn_radius_m for x in ray_positions(params)]
        radii[f] = [r for r in radii[f] if r is not None]
    assert lim.r_forward_m == pytest.approx(min(radii[1.0]), rel=1e-9)
    assert lim.r_reverse_m == pytest.approx(min(radii[-1.0]), rel=1e-9)
    assert lim.v_forward_m_s == 0.14
    assert lim.v_reverse_m_s == pytest.approx(abs(steady_state(params, (-1.0, 0.0, 0.0), fidelity).u), rel=1e-12)
    assert lim.v_reverse_m_s == pytest.approx(0.084, abs=5e-4)
    if fidelity == "paper":
        # The paper model is mirror-symmetric in f: backing turns as tightly.
        assert lim.r_reverse_m == pytest.approx(lim.r_forward_m, rel=1e-9)
        assert lim.r_forward_m == pytest.approx(1.32, abs=0.01)
    else:
        assert lim.r_forward_m == pytest.approx(0.87, abs=0.01)
        assert lim.r_reverse_m != pytest.approx(lim.r_forward_m, rel=1e-3)
        assert lim.r_both_m == max(lim.r_forward_m, lim.r_reverse_m)


def test_turn_limits_margin_and_no_reversing(params):
    base = turn_limits(params, u_ref_m_s=0.14, f_min_hz=-1.0, alpha_max_deg=80.0)
    wide = turn_limits(params, u_ref_m_s=0.14, f_min_hz=-1.0, alpha_max_deg=80.0, margin=1.15)
    assert wide.r_forward_m == pytest.approx(1.15 * base.r_forward_m)
    assert wide.r_reverse_m == pytest.approx(1.15 * base.r_reverse_m)
    ahead = turn_limits(params, u_ref_m_s=0.14, f_min_hz=0.0, alpha_max_deg=80.0)
    assert not ahead.can_reverse and ahead.r_reverse_m == math.inf and ahead.v_reverse_m_s == 0.0
    assert ahead.r_both_m == ahead.r_forward_m
    with pytest.raises(UserError):
        TurnLimits(1.0, math.inf, 0.14, 0.08)


def test_current_radius_against_integrated_kinematics():
    v, r_water, c = 0.14, 1.0, 0.05
    e = c / v
    omega = v / r_water
    # A full-rate turn in a current: the ground track is a trochoid; its curvature radius
    # runs from R (1 - e)^2 (heading upstream) to R (1 + e)^2 (downstream).
    dt = 0.01
    t = np.arange(0.0, 2 * 2 * math.pi / omega, dt)
    # RK4 of x' = v cos(psi) + c, y' = v sin(psi) with psi = omega t (exact in time here).
    xy = np.zeros((len(t), 2))
    for i in range(len(t) - 1):
        def f(tt):
            return np.array([v * math.cos(omega * tt) + c, v * math.sin(omega * tt)])
        k1, k2, k4 = f(t[i]), f(t[i] + dt / 2), f(t[i] + dt)
        xy[i + 1] = xy[i] + dt / 6 * (k1 + 4 * k2 + k4)
    vel = np.gradient(xy, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    radius = np.linalg.norm(vel, axis=1) ** 3 / np.abs(vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0])
    inner = radius[5:-5]
    assert inner.max() == pytest.approx(r_water * (1 + e) ** 2, rel=1e-4)
    assert inner.min() == pytest.approx(r_water * (1 - e) ** 2, rel=1e-4)
    assert current_radius_m(r_water, v, c) == pytest.approx(r_water * (1 + e) ** 2)

    # Following a ground circle of that radius needs the full turn rate exactly once per lap
    # (downstream), and a tighter circle needs more: the heading that keeps the ground
    # velocity on the circle's tangent, differentiated numerically along the circle.
    def peak_rate(rho):
        theta = np.linspace(0.0, 2 * math.pi, 20001)
        tangent = np.c_[np.cos(theta), np.sin(theta)]
        cur = np.array([c, 0.0])
        along = tangent @ cur
        cross = tangent[:, 0] * cur[1] - tangent[:, 1] * cur[0]
        ground = along + np.sqrt(v ** 2 - cross ** 2)
        water = ground[:, None] * tangent - cur
        heading = np.unwrap(np.arctan2(water[:, 1], water[:, 0]))
        return np.max(np.abs(np.gradient(heading, theta) * ground / rho))
    rho = current_radius_m(r_water, v, c)
    assert peak_rate(rho) == pytest.approx(omega, rel=1e-5)
    assert peak_rate(0.95 * rho) > 1.02 * omega


def test_with_current_widens_each_direction_for_its_own_speed():
    lim = TurnLimits(0.9, 0.8, 0.14, 0.084)
    w = with_current(lim, 0.03)
    assert w.r_forward_m == pytest.approx(0.9 * (1 + 0.03 / 0.14) ** 2)
    assert w.r_reverse_m == pytest.approx(0.8 * (1 + 0.03 / 0.084) ** 2)
    assert (w.v_forward_m_s, w.v_reverse_m_s, w.current_m_s) == (0.14, 0.084, 0.03)
    fast = with_current(lim, 0.09)  # faster than the reverse speed: no backing against it
    assert not fast.can_reverse
    # a vessel that backs along straights only still does so in a current
    assert with_current(TurnLimits(0.9, 0.8, 0.14, 0.084, reverse_arcs=False), 0.03).reverse_arcs is False
    with pytest.raises(UserError):
        with_current(lim, 0.14)
    with pytest.raises(UserError):
        with_current(w, 0.01)
    p = Path(ORIGIN, (Segment("S", 1.4, 1), Segment("S", 0.84, -1)), w)
    assert p.time_s == pytest.approx(20.0)
    lo, hi = p.time_bounds_s()
    assert lo == pytest.approx(1.4 / 0.17 + 0.84 / 0.114) and hi == pytest.approx(1.4 / 0.11 + 0.84 / 0.054)


# --- Dubins ---------------------------------------------------------------------------------------------------

def test_dubins_closed_forms():
    d = 2.5
    cases = [  # goal, length, word (None where two mirror words tie)
        ((4.0, 0.0, 0.0), 4.0, "S"),
        ((0.0, 2 * R, math.pi), math.pi * R, "R"),            # a U-turn 2R wide, to starboard
        ((0.0, -2 * R, math.pi), math.pi * R, "L"),
        ((R, R, math.pi / 2), math.pi * R / 2, "R"),          # a quarter turn to starboard ends north-east
        ((0.0, 2 * R + d, math.pi), math.pi * R + d, "RSR"),  # quarter, d east, quarter
        ((0.0, -2 * R - d, math.pi), math.pi * R + d, "LSL"),
        ((2 * R, 2 * R + d, 0.0), math.pi * R + d, "RSL"),    # quarter to starboard, d east, quarter to port
        # Dead ahead at 6R with the heading reversed: port by asin(1/3), the inner tangent, round to starboard.
        ((6 * R, 0.0, math.pi), R * (math.sqrt(32) + math.pi + 2 * math.asin(1 / 3)), None),
        # Back to the start heading the other way: the keyhole, pi/3 + 5 pi/3 + pi/3.
        ((0.0, 0.0, math.pi), 7 * math.pi * R / 3, None),
    ]
    for goal, length, word in cases:
        p = dubins_path(ORIGIN, goal, UNIT)
        assert p.length_m == pytest.approx(length, abs=1e-9), goal
        assert p.reverse_length_m == 0.0
        if word is not None:
            assert p.word.replace("+", "") == word, goal
        else:
            assert len(p.word) == 6, goal
        assert np.allclose(p.end[:2], goal[:2], atol=1e-9) and abs(ssa(p.end[2] - goal[2])) < 1e-9


def test_dubins_loops_where_the_goal_is_within_4r():
    # A U-turn narrower than the turning circle: the bulb, a CCC word with the long middle arc.
    p = dubins_path(ORIGIN, (0.0, 0.5 * R, math.pi), UNIT)
    assert p.word.replace("+", "") in ("LRL", "RLR")
    assert p.segments[1].length_m > math.pi * R
    ends = dubins_candidates(np.array([ORIGIN]), np.array([(0.0, 0.5 * R, math.pi)]), R)
    csc = [i for i, w in enumerate(ends.words) if w[1] == "S"]
    assert p.length_m < np.nanmin(np.abs(ends.lengths_m[csc]).sum(axis=-1))


def test_every_word_ends_on_the_goal_by_numerical_integration():
    starts, goals = random_poses(120, 1), random_poses(120, 2)
    sets = [("dubins", dubins_candidates(starts, goals, R)),
            ("reverse dubins", reverse_dubins_candidates(starts, goals, 0.9)),
            ("reeds-shepp", reeds_shepp_candidates(starts, goals, R)),
            ("backing straight", backing_straight_candidates(starts, goals, 0.9))]
    for name, ws in sets:
        seen = set()
        for w in range(len(ws.words)):
            ok = np.flatnonzero(~np.isnan(ws.lengths_m[w]).any(axis=-1))
            assert len(ok) > 0, (name, ws.words[w])  # every word solves some pair
            for n in ok[:2]:
                end = integrate(starts[n], ws.words[w], ws.lengths_m[w, n, :len(ws.words[w])], ws.radius_m[w])
                assert np.allclose(end[:2], goals[n, :2], atol=1e-7), (name, ws.words[w])
                assert abs(ssa(end[2] - goals[n, 2])) < 1e-7, (name, ws.words[w])
            seen.add(ws.words[w])
        assert len(seen) == {"dubins": 6, "reverse dubins": 6, "reeds-shepp": 18, "backing straight": 4}[name]


def test_backing_straight_words_recover_the_path_that_made_the_goal():
    # Forwards round a circle, back along a line, forwards round another: integrate a random
    # such path (independently, RK4) and the closed form must give back its lengths, as the
    # tangent between the two circles is unique for each pair of turn signs.
    rng = np.random.default_rng(11)
    for _ in range(40):
        w = str(rng.choice(["L", "R"])) + "S" + str(rng.choice(["L", "R"]))
        lengths = np.array([rng.uniform(0.05, 1.9) * math.pi * 0.9, -rng.uniform(0.1, 3.0),
                            rng.uniform(0.05, 1.9) * math.pi * 0.9])
        start = random_poses(1, int(rng.integers(1 << 30)))[0]
        goal = integrate(start, w, lengths, 0.9)
        ws = backing_straight_candidates(start, goal, 0.9)
        got = ws.lengths_m[ws.words.index(w), 0, :3]
        assert np.allclose(got, lengths, atol=1e-6), (w, got, lengths)
    # Straight behind: the straight alone, no turn (not two full circles).
    ws = backing_straight_candidates(ORIGIN, (-2.0, 0.0, 0.0), 0.9)
    assert np.allclose(ws.lengths_m[:, 0, :3], [0.0, -2.0, 0.0])


def test_backing_along_straights_only():
    # A vessel that cannot steer a backing turn (reverse_arcs False) still backs, but every
    # backing segment of its plans is straight; a Reeds-Shepp shortest path is never beaten
    # by these words (Reeds and Shepp's words are complete for the shortest path).
    a, b = random_poses(300, 12), random_poses(300, 13)
    straight = TurnLimits(R, R, 0.14, 0.084, reverse_arcs=False)
    best = fastest_legs(a, b, straight)
    kinds = np.array([[KAPPA[c] for c in w.ljust(5, "S")] for w in best.word])
    assert not np.any((best.lengths_m < -1e-12) & (kinds != 0))
    assert np.any(best.lengths_m < -1e-3)                                   # and it does back
    t_fwd = dubins_length_m(a, b, R) / 0.14
    assert np.all(best.time_s <= t_fwd + 1e-9) and np.all(best.time_s >= fastest_legs(a, b, KNIFEBOT).time_s - 1e-9)
    unit_straight = TurnLimits(R, R, 1.0, 1.0, reverse_arcs=False)
    assert np.all(fastest_legs(a, b, unit_straight).time_s >= shortest_reeds_shepp_m(a, b, R) - 1e-9)
    plan = plan_course(ORIGIN, [(0.85, 0.0), (0.85, 0.85), (0.0, 0.85)], straight)
    smp = plan.path.sample(0.02)
    assert plan.reverse_length_m > 0.0 and np.all(np.abs(smp.curvature_1_m[smp.direction < 0]) < 1e-12)
    assert plan.time_s < plan_course(ORIGIN, [(0.85, 0.0), (0.85, 0.85), (0.0, 0.85)], straight, reverse=False).time_s


def test_dubins_invariance_and_mirror():
    starts, goals = random_poses(300, 3), random_poses(300, 4)
    base = dubins_length_m(starts, goals, R)
    a, shift = 0.7, np.array([3.0, -2.0])
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])

    def move(p):
        return np.c_[p[:, :2] @ rot.T + shift, p[:, 2] + a]
    assert np.allclose(dubins_length_m(move(starts), move(goals), R), base, atol=1e-9)

    def mirror(p):
        return np.c_[p[:, 0], -p[:, 1], -p[:, 2]]
    assert np.allclose(dubins_length_m(mirror(starts), mirror(goals), R), base, atol=1e-9)
    assert np.all(base >= np.hypot(*(goals[:, :2] - starts[:, :2]).T) - 1e-12)


# --- Reeds-Shepp ----------------------------------------------------------------------------------------------

def test_reeds_shepp_closed_forms():
    p = reeds_shepp_path(ORIGIN, (3.0, 0.0, 0.0), UNIT)
    assert p.word == "S+" and p.length_m == pytest.approx(3.0)
    p = reeds_shepp_path(ORIGIN, (-3.0, 0.0, 0.0), UNIT)                 # straight behind: back up
    assert p.word == "S-" and p.reverse_length_m == pytest.approx(3.0)
    p = reeds_shepp_path(ORIGIN, (R, R, math.pi / 2), UNIT)
    assert p.word == "R+" and p.length_m == pytest.approx(math.pi * R / 2)
    p = reeds_shepp_path(ORIGIN, (-R, R, -math.pi / 2), UNIT)            # backing round a starboard centre
    assert p.word == "R-" and p.length_m == pytest.approx(math.pi * R / 2)
    # Turning round on the spot: the heading turns at 1/R at most, so pi R is a lower bound,
    # and a three-point turn reaches it.
    p = reeds_shepp_path(ORIGIN, (0.0, 0.0, math.pi), UNIT)
    assert p.length_m == pytest.approx(math.pi * R) and p.n_cusps == 2


def test_reeds_shepp_sideways_shift_needs_a_cusp():
    # Shifted sideways by d < 2R, same heading: parallel parking. Forwards it takes a loop;
    # with a cusp, far less, and for small d the length grows as 2 sqrt(2 d R) (the shift is
    # the Lie bracket of driving and turning).
    for d in (0.3 * R, R, 1.9 * R):
        p = reeds_shepp_path(ORIGIN, (0.0, d, 0.0), UNIT)
        assert p.n_cusps >= 1
        assert p.length_m < dubins_length_m(ORIGIN, (0.0, d, 0.0), R)[0]
    for d in (1e-5 * R, 1e-4 * R):
        length = shortest_reeds_shepp_m(ORIGIN, (0.0, d, 0.0), R)[0]
        assert length == pytest.approx(2 * math.sqrt(2 * d * R), rel=2e-3)


def test_reeds_shepp_metric_properties():
    a, b, c = random_poses(300, 5), random_poses(300, 6), random_poses(300, 7)
    ab = shortest_reeds_shepp_m(a, b, R)
    assert np.allclose(shortest_reeds_shepp_m(b, a, R), ab, atol=1e-9)       # symmetric
    assert np.all(shortest_reeds_shepp_m(a, c, R) <= ab + shortest_reeds_shepp_m(b, c, R) + 1e-9)

    def mirror(p):
        return np.c_[p[:, 0], -p[:, 1], -p[:, 2]]
    assert np.allclose(shortest_reeds_shepp_m(mirror(a), mirror(b), R), ab, atol=1e-9)
    assert np.all(ab <= dubins_length_m(a, b, R) + 1e-9)
    assert np.all(ab >= np.hypot(*(b[:, :2] - a[:, :2]).T) - 1e-12)


def test_reeds_shepp_times_against_dubins():
    a, b = random_poses(300, 8), random_poses(300, 9)
    # Equal speeds: the time is the shortest length over the words.
    assert np.allclose(fastest_legs(a, b, UNIT).time_s, shortest_reeds_shepp_m(a, b, R), atol=1e-9)
    # Never slower than forwards only; with reversing all but impossible it is the Dubins path.
    t_rs = fastest_legs(a, b, KNIFEBOT).time_s
    t_fwd = dubins_length_m(a, b, R) / 0.14
    assert np.all(t_rs <= t_fwd + 1e-9) and np.any(t_rs < t_fwd - 1.0)
    crawl = TurnLimits(R, R, 0.14, 1e-9)
    assert np.allclose(fastest_legs(a, b, crawl).time_s, t_fwd, rtol=1e-12)
    assert np.allclose(fastest_legs(a, b, KNIFEBOT, reverse=False).time_s, t_fwd, rtol=1e-12)
    # Two radii: forwards-only words at the forward radius, so never slower than Dubins at it.
    two = TurnLimits(0.8, 1.1, 0.14, 0.084)
    assert np.all(fastest_legs(a, b, two).time_s <= dubins_length_m(a, b, 0.8) / 0.14 + 1e-9)


# --- paths and samples ----------------------------------------------------------------------------------------

def test_samples_are_continuous_and_exact_at_ends_and_cusps():
    path = plan_course(ORIGIN, [(0.85, 0.0), (0.85, 0.85), (0.0, 0.85)], TurnLimits(R, 1.1, 0.14, 0.084)).path
    assert path.n_cusps >= 2
    ds = 0.05
    smp = path.sample(ds)
    step = np.hypot(np.diff(smp.x_m), np.diff(smp.y_m))
    assert np.all(step <= ds + 1e-12) and np.all(np.diff(smp.s_m) >= 0)
    assert np.all(np.abs(np.diff(smp.heading_rad)) <= ds / 1.1 + 1e-9)       # heading continuous, cusps too
    cusp = np.diff(smp.leg) == 1
    assert np.array_equal(np.flatnonzero(np.diff(smp.direction) != 0), np.flatnonzero(cusp))
    assert np.allclose(np.abs(np.diff(smp.course_rad)[cusp]), math.pi, atol=1e-12)
    assert np.all(np.abs(np.diff(smp.course_rad)[~cusp]) <= ds / 1.1 + 1e-9)
    assert np.all(np.diff(smp.s_m)[cusp] == 0) and np.all(np.diff(smp.s_m)[~cusp] > 0)
    assert smp.leg[-1] == path.n_cusps
    assert np.all(np.abs(smp.curvature_1_m) <= 1 / 1.1 + 1e-12)
    assert smp.t_s[-1] == pytest.approx(path.time_s)
    assert np.allclose(smp.course_rad - smp.heading_rad, np.where(smp.direction < 0, math.pi, 0.0))
    for s_end in np.cumsum([seg.length_m for seg in path.segments]):
        i = np.flatnonzero(np.abs(smp.s_m - s_end) < 1e-12)
        assert len(i) >= 1
        x, y, psi = path.pose_at(s_end)
        assert np.allclose([smp.x_m[i[0]], smp.y_m[i[0]], smp.heading_rad[i[0]]], [x, y, psi], atol=1e-12)
    x, y, psi = path.pose_at(smp.s_m)
    assert np.allclose(x, smp.x_m) and np.allclose(y, smp.y_m) and np.allclose(psi, smp.heading_rad)


def test_path_segments_and_concat():
    p = Path(ORIGIN, (Segment("R", math.pi * R / 2, 1, R), Segment("S", 1.0, -1)), KNIFEBOT)
    assert np.allclose(p.end, (R, R - 1.0, math.pi / 2))
    assert p.time_s == pytest.approx(math.pi * R / 2 / 0.14 + 1 / 0.084) and p.word == "R+S-"
    smp = p.sample(0.1)
    assert np.allclose(smp.curvature_1_m[smp.direction > 0], 1 / R)
    q = Path(p.end, (Segment("L", 0.5, 1, R),), KNIFEBOT)
    pq = Path.concat([p, q])
    assert pq.length_m == pytest.approx(p.length_m + 0.5) and pq.n_cusps == 2
    with pytest.raises(UserError):
        Path.concat([q, p])
    with pytest.raises(UserError):
        Segment("R", 1.0, 1)  # an arc without a radius


# --- the planner ----------------------------------------------------------------------------------------------

def test_dynamic_programming_equals_brute_force():
    start, wps = (0.0, 0.0, 0.3), np.array([(2.0, 1.0), (2.5, -1.5), (0.0, -2.0)])
    for reverse in (False, True):
        plan = plan_course(start, wps, KNIFEBOT, headings=4, reverse=reverse)
        sets = heading_sets(start[:2], wps, 4, reverse)
        h0, h1, h2 = np.meshgrid(*sets, indexing="ij")
        h0, h1, h2 = h0.ravel(), h1.ravel(), h2.ravel()
        n = len(h0)
        leg0 = fastest_legs(np.tile(start, (n, 1)), np.c_[np.tile(wps[0], (n, 1)), h0], KNIFEBOT, reverse).time_s
        leg1 = fastest_legs(np.c_[np.tile(wps[0], (n, 1)), h0], np.c_[np.tile(wps[1], (n, 1)), h1], KNIFEBOT,
                            reverse).time_s
        leg2 = fastest_legs(np.c_[np.tile(wps[1], (n, 1)), h1], np.c_[np.tile(wps[2], (n, 1)), h2], KNIFEBOT,
                            reverse).time_s
        total = leg0 + leg1 + leg2
        assert plan.time_s == pytest.approx(total.min(), rel=1e-12)
        best = np.argmin(total)
        assert np.allclose(plan.headings_rad, [h0[best], h1[best], h2[best]]) or \
            np.isclose(np.sort(total)[1], total[best], rtol=1e-12)


def _brute_force_cost(start, wps, cusp, sd=0.0):
    """The fastest objective through three waypoints by brute force over every heading combination
    (4 a waypoint) and every (first, last) direction class of every leg: each leg's time, ``cusp``
    for a change of direction between legs, and for leaving the start against its motion ``sd``
    (1 forwards, -1 backing) that fraction of it, by the first direction of the first leg's class."""
    sets = heading_sets(start[:2], wps, 4, True)
    poses = [np.array([start])] + [np.c_[np.tile(w, (len(h), 1)), h] for w, h in zip(wps, sets)]
    legs = []  # legs[i][class, a, b]
    for a, b in zip(poses, poses[1:]):
        s_, g_ = np.repeat(a, len(b), axis=0), np.tile(b, (len(a), 1))
        legs.append(fastest_legs(s_, g_, KNIFEBOT, cusp_s=cusp, by_ends=True).time_s.reshape(4, len(a), len(b)))
    best = math.inf
    for c0, c1, c2 in np.ndindex(4, 4, 4):
        junctions = (c0 % 2 != c1 // 2) + (c1 % 2 != c2 // 2)
        first = cusp * (max(0.0, -sd) if c0 // 2 == 0 else max(0.0, sd))
        t = (legs[0][c0, 0][:, None, None] + legs[1][c1][:, :, None] + legs[2][c2][None, :, :]).min()
        best = min(best, t + cusp * junctions + first)
    return best


def test_dynamic_programming_with_a_cusp_charge_equals_brute_force():
    # The charge makes the direction of arrival part of the state: brute force over every
    # heading combination and every (first, last) direction class of every leg.
    start, wps, cusp = (0.0, 0.0, 0.3), np.array([(0.6, 0.9), (-0.5, 0.4), (0.4, -0.8)]), 6.0
    plan = plan_course(start, wps, KNIFEBOT, headings=4, cusp_s=cusp)
    assert plan.cost_s == pytest.approx(_brute_force_cost(start, wps, cusp), rel=1e-12)
    assert plan.cost_s == pytest.approx(plan.time_s + cusp * plan.path.n_cusps, rel=1e-12)
    free = plan_course(start, wps, KNIFEBOT, headings=4)
    assert free.time_s <= plan.time_s and plan.path.n_cusps <= free.path.n_cusps
    assert plan.cost_s <= free.time_s + cusp * free.path.n_cusps + 1e-9


@pytest.mark.parametrize("sd", [-1.0, -0.4, 0.0, 0.7, 1.0])
def test_a_start_under_way_charges_the_cusp_of_setting_off_the_other_way(sd):
    # The cusp charge's brute force, with the first leg's charge for leaving the start against its motion.
    start, wps, cusp = (0.0, 0.0, 0.3), np.array([(0.6, 0.9), (-0.5, 0.4), (0.4, -0.8)]), 6.0
    plan = plan_course(start, wps, KNIFEBOT, headings=4, cusp_s=cusp, start_direction=sd)
    assert plan.cost_s == pytest.approx(_brute_force_cost(start, wps, cusp, sd), rel=1e-12)
    assert plan.start_direction == sd


def test_a_vessel_under_way_sets_off_the_way_it_moves_when_turning_back_costs_more():
    # Two waypoints straight astern: from rest the plan backs straight to them (S-S-, no cusp).
    wps = [(-1.5, 0.0), (-3.0, 0.0)]
    rest = plan_course(ORIGIN, wps, KNIFEBOT)
    assert rest.path.word == "S-S-" and rest.cost_s == pytest.approx(3.0 / 0.084)
    # backing already: the same plan, nothing charged; swimming forwards, one cusp's charge (1.5 s)
    back = plan_course(ORIGIN, wps, KNIFEBOT, cusp_s=1.5, start_direction=-1.0)
    assert back.path.word == "S-S-" and back.cost_s == pytest.approx(back.time_s)
    fwd = plan_course(ORIGIN, wps, KNIFEBOT, cusp_s=1.5, start_direction=1.0)
    assert fwd.path.word == "S-S-" and fwd.cost_s == pytest.approx(fwd.time_s + 1.5)
    # a reversal dearer than any forward turn: swimming forwards, the plan sets off forwards
    dear = plan_course(ORIGIN, wps, KNIFEBOT, cusp_s=1e4, start_direction=1.0)
    assert dear.path.segments[0].direction == 1 and dear.path.n_cusps == 0
    assert dear.cost_s == pytest.approx(plan_course(ORIGIN, wps, KNIFEBOT, reverse=False).time_s)
    # ... and a pose replanned under way keeps the setting
    assert rest.replan(ORIGIN, 1, start_direction=1.0).start_direction == 1.0


def test_a_candidate_that_misses_its_goal_is_never_chosen():
    goal = np.array([(2.0, 0.0, 0.0)])
    good = dubins_candidates(np.array([ORIGIN]), goal, R)
    bogus = WordSet(("S",), np.array([[[1.0, 0.0, 0.0, 0.0, 0.0]]]), np.array([R]))  # short, and wrong
    best = fastest(np.array([ORIGIN]), goal, bogus + good, 1.0, 0.0)
    assert best.word[0] in good.words and best.time_s[0] == pytest.approx(2.0)
    assert np.abs(best.lengths_m[0]).sum() == pytest.approx(2.0)
    alone = fastest(np.array([ORIGIN]), goal, bogus, 1.0, 0.0)
    assert alone.time_s[0] == math.inf


def test_plan_passes_every_waypoint_with_its_heading():
    wps = np.array([(4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)])
    for reverse in (False, True):
        plan = plan_course(ORIGIN, wps, KNIFEBOT, reverse=reverse)
        x, y, psi = plan.path.pose_at(plan.waypoint_s_m)
        assert np.allclose(np.c_[x, y], wps, atol=1e-9)
        assert np.allclose(ssa(psi - plan.headings_rad), 0.0, atol=1e-9)
        assert plan.waypoint_s_m[-1] == pytest.approx(plan.length_m)
        assert plan.waypoint_t_s[-1] == pytest.approx(plan.time_s)
        j = plan.to_json()
        assert j["planned_time_s"] == plan.time_s and len(j["headings_deg"]) == 4


def test_collinear_waypoints_are_one_straight():
    plan = plan_course(ORIGIN, [(2.0, 0.0), (4.0, 0.0), (6.0, 0.0)], KNIFEBOT, headings=7)
    assert plan.path.word == "S+S+S+" and plan.time_s == pytest.approx(6.0 / 0.14)
    diag = plan_course((0.0, 0.0, math.atan2(1, 2)), [(2.0, 1.0), (4.0, 2.0)], KNIFEBOT, headings=5)
    assert diag.length_m == pytest.approx(math.hypot(4, 2))


def test_waypoints_behind_are_reached_backing():
    plan = plan_course(ORIGIN, [(-1.5, 0.0), (-3.0, 0.0)], KNIFEBOT)
    assert plan.path.word == "S-S-" and plan.time_s == pytest.approx(3.0 / 0.084)
    fwd = plan_course(ORIGIN, [(-1.5, 0.0), (-3.0, 0.0)], KNIFEBOT, reverse=False)
    assert fwd.reverse_length_m == 0.0 and fwd.time_s > plan.time_s


def test_narrow_lanes_loop_forwards_and_cusp_backing():
    # A U-turn 1.2 m wide with a turning circle of 2.6 m: forwards the path bulges out of the
    # lanes on both sides (the keyhole, split between the two waypoints of the turn).
    wps = [(4.0, 0.0), (4.0, 1.2), (0.0, 1.2)]
    fwd = plan_course(ORIGIN, wps, KNIFEBOT, reverse=False)
    smp = fwd.path.sample(0.02)
    assert smp.y_m.min() < -0.5 and smp.y_m.max() > 1.2 + 0.5 and fwd.reverse_length_m == 0.0
    assert np.all(np.abs(smp.curvature_1_m) <= 1 / R + 1e-12)
    rev = plan_course(ORIGIN, wps, KNIFEBOT)
    assert rev.time_s <= fwd.time_s
    # Three waypoints 0.85 m apart, inside the turning circle: backing is far faster.
    close = [(0.85, 0.0), (0.85, 0.85), (0.0, 0.85)]
    fwd, rev = plan_course(ORIGIN, close, KNIFEBOT, reverse=False), plan_course(ORIGIN, close, KNIFEBOT)
    assert rev.path.n_cusps >= 2 and rev.time_s < 0.7 * fwd.time_s


def test_first_waypoint_inside_the_turning_circle_and_replanning():
    wps = np.array([(0.0, 0.6), (5.0, 0.6), (5.0, 4.0)])
    plan = plan_course(ORIGIN, wps, KNIFEBOT, reverse=False)
    x, y, _ = plan.path.pose_at(plan.waypoint_s_m[0])
    assert math.hypot(x - 0.0, y - 0.6) < 1e-9 and plan.length_m > 4 * R  # a loop to reach it
    moved = (2.0, 1.0, 0.2)
    again = plan.replan(moved, 1)
    assert again.start == moved and np.array_equal(again.waypoints_m, wps[1:])
    assert again.reverse is False and again.n_headings == plan.n_headings
    x, y, _ = again.path.pose_at(again.waypoint_s_m)
    assert np.allclose(np.c_[x, y], wps[1:], atol=1e-9)
    with pytest.raises(UserError):
        plan.replan(moved, 3)


def test_plan_is_fast_enough_to_replan_during_a_run():
    wps = [(4.0, 0.0), (4.0, 1.0), (0.0, 1.0), (0.0, 2.0), (4.0, 2.0), (4.0, 3.0)]
    plan = plan_course(ORIGIN, wps, TurnLimits(0.87, 0.83, 0.14, 0.084))
    assert plan.plan_s < 1.0


def test_bad_input_is_refused():
    with pytest.raises(UserError):
        plan_course((0.0, 0.0), [(1.0, 1.0)], KNIFEBOT)
    with pytest.raises(UserError):
        plan_course(ORIGIN, np.zeros((0, 2)), KNIFEBOT)
    with pytest.raises(UserError):
        plan_course(ORIGIN, [(1.0, 1.0)], KNIFEBOT, headings=2)
    for sd in (1.5, -1.01, math.nan):
        with pytest.raises(UserError, match="start direction"):
            plan_course(ORIGIN, [(1.0, 1.0)], KNIFEBOT, start_direction=sd)


# --- straights through the waypoints --------------------------------------------------------------------------

TWO_RADII = TurnLimits(0.87, 0.83, 0.14, 0.084)
COURSES = {  # start, waypoints, limits
    "lawn": (ORIGIN, [(4.0, 0.0), (4.0, 1.0), (0.0, 1.0), (0.0, 2.0), (4.0, 2.0), (4.0, 3.0)], TWO_RADII),
    "square": (ORIGIN, [(4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)], KNIFEBOT),
    "close": (ORIGIN, [(0.85, 0.0), (0.85, 0.85), (0.0, 0.85)], KNIFEBOT),
    "zig": ((0.0, 0.0, 0.3), [(2.0, 1.0), (2.5, -1.5), (0.0, -2.0)], KNIFEBOT),
}
# The plans of these courses before the straights existed: (course, reverse, cusp_s) -> (word, time).
PLANS_WITHOUT_STRAIGHTS = {
    ("lawn", False, 0.0): ("L+S+R+R+S+R+R+S+L+L+S+L+L+S+R+R+S+L+", 116.11018702851408),
    ("lawn", True, 0.0): ("L+S+R+R+S+R+R+S+L+L+R-L+L+S+R+R+S+L+", 116.02720381039434),
    ("lawn", True, 3.0): ("L+S+R+R+S+R+R+S+L+L+S+L+L+S+R+R+S+L+", 116.11018702851408),
    ("square", True, 0.0): ("L+S+R+R+S+R+R+S+R+R+S+R+", 118.98488675024133),
    ("close", False, 0.0): ("R+S+L+L+R+L+L+S+R+", 69.8690943785031),
    ("close", True, 0.0): ("L+R+L-R+L-R+L-R+L+", 36.03314571960357),
    ("close", True, 3.0): ("L+S+R+R+L+R-L-L-S-R-", 41.29331016013613),
    ("zig", True, 0.0): ("R+S+L+L+S+L+L+S+R+", 57.93569821385422),
}


def check_straights(plan, d):
    """Each waypoint is passed on a straight d long centred on it (the last: the half before it)."""
    smp = plan.path.sample(0.02)
    n = len(plan.waypoints_m)
    for i, (wp, s_wp, h) in enumerate(zip(plan.waypoints_m, plan.waypoint_s_m, plan.headings_rad)):
        lo, hi = s_wp - d / 2, (s_wp if i == n - 1 else s_wp + d / 2)
        x, y, psi = plan.path.pose_at(s_wp)
        assert math.hypot(x - wp[0], y - wp[1]) < 1e-9 and abs(ssa(psi - h)) < 1e-9
        inside = (smp.s_m > lo + 1e-9) & (smp.s_m < hi - 1e-9)  # the ends may be cusps, sampled twice
        assert inside.sum() >= 5
        assert np.all(smp.curvature_1_m[inside] == 0.0)
        direction = smp.direction[inside]
        assert np.all(direction == direction[0])
        travel = direction[0] * np.array([math.cos(h), math.sin(h)])   # backing: along the heading + pi
        s = np.linspace(lo, hi, 11)
        x, y, psi = plan.path.pose_at(s)
        assert np.allclose(np.c_[x, y], wp + (s - s_wp)[:, None] * travel, atol=1e-9)
        assert np.allclose(ssa(psi - h), 0.0, atol=1e-9)
    assert plan.waypoint_s_m[-1] == pytest.approx(plan.length_m) and plan.waypoint_t_s[-1] == pytest.approx(plan.time_s)


@pytest.mark.parametrize("name", sorted(COURSES))
def test_waypoints_are_passed_on_straights(name):
    start, wps, lim = COURSES[name]
    for reverse in (False, True):
        for d in (0.3, 0.8):
            plan = plan_course(start, wps, lim, reverse=reverse, pass_straight_m=d)
            check_straights(plan, d)
            assert plan.pass_straight_m == d and plan.to_json()["pass_straight_m"] == d
            if not reverse:
                assert plan.reverse_length_m == 0.0


def test_no_straight_plans_as_before():
    for (name, reverse, cusp), (word, t) in PLANS_WITHOUT_STRAIGHTS.items():
        start, wps, lim = COURSES[name]
        plan = plan_course(start, wps, lim, reverse=reverse, cusp_s=cusp, pass_straight_m=0.0)
        assert plan.path.word == word and plan.time_s == pytest.approx(t, rel=1e-12), (name, reverse, cusp)
        default = plan_course(start, wps, lim, reverse=reverse, cusp_s=cusp)
        assert default.path.word == word and default.time_s == plan.time_s
        assert np.array_equal(default.headings_rad, plan.headings_rad)


def test_straights_on_a_line_ahead_are_one_straight():
    for d in (0.5, 1.2):
        plan = plan_course(ORIGIN, [(2.0, 0.0), (4.0, 0.0)], KNIFEBOT, headings=8, pass_straight_m=d)
        assert set(plan.path.word) <= {"S", "+"} and plan.path.radius_m == math.inf
        assert plan.time_s == pytest.approx(4.0 / 0.14, rel=1e-12)
        assert plan.time_s == pytest.approx(plan_course(ORIGIN, [(2.0, 0.0), (4.0, 0.0)], KNIFEBOT, headings=8).time_s)
        assert np.allclose(plan.waypoint_s_m, [2.0, 4.0]) and np.allclose(plan.path.end, (4.0, 0.0, 0.0))


@pytest.mark.parametrize("name", sorted(COURSES))
def test_straights_never_make_a_course_faster(name):
    start, wps, lim = COURSES[name]
    for reverse in (False, True):
        free = plan_course(start, wps, lim, reverse=reverse)
        for d in (0.4, 1.0):
            assert plan_course(start, wps, lim, reverse=reverse, pass_straight_m=d).time_s >= free.time_s - 1e-9


def test_waypoints_behind_are_passed_backing_on_straights():
    wps = [(-1.5, 0.0), (-3.0, 0.0)]
    for d in (0.6, 1.4):
        plan = plan_course(ORIGIN, wps, KNIFEBOT, pass_straight_m=d)
        assert plan.path.word == "S-S-S-S-" and plan.time_s == pytest.approx(3.0 / 0.084, rel=1e-12)
        assert np.allclose(ssa(plan.headings_rad), 0.0)            # facing north, travelling south
        check_straights(plan, d)
        smp = plan.path.sample(0.05)
        assert np.all(smp.direction == -1) and np.allclose(ssa(smp.course_rad - math.pi), 0.0)
    # A turn between waypoints behind and a waypoint ahead: backing through some, forwards through others.
    plan = plan_course(ORIGIN, [(-1.5, 0.0), (-3.0, 0.0), (-3.0, 2.5), (0.0, 2.5)], KNIFEBOT, pass_straight_m=0.6)
    check_straights(plan, 0.6)
    assert plan.reverse_length_m > 0.0


def test_straights_in_a_current_are_straight_over_ground():
    from kbctrl.plan.planner import plan_course_in_current
    start, wps, lim = COURSES["square"]
    c, d = np.array([0.03, -0.02]), 0.8
    for reverse in (False, True):
        plan = plan_course_in_current(start, wps, lim, c, reverse=reverse, pass_straight_m=d)
        assert plan.pass_straight_m == d
        ground = plan.ground_samples(0.005)
        xy = np.c_[ground.x_m, ground.y_m]
        for i, (wp, s_wp) in enumerate(zip(plan.waypoints_m, plan.waypoint_s_m)):
            hi = s_wp if i == len(wps) - 1 else s_wp + d / 2
            inside = (ground.s_m >= s_wp - d / 2 + 1e-9) & (ground.s_m <= hi + 1e-12)
            seg = xy[inside]
            assert np.min(np.hypot(*(seg - wp).T)) < 0.02
            chord = (seg[-1] - seg[0]) / np.linalg.norm(seg[-1] - seg[0])
            off = (seg - seg[0]) @ np.array([-chord[1], chord[0]])
            assert np.max(np.abs(off)) < 1e-9                           # a straight over ground
            assert np.all(ground.curvature_1_m[inside][1:-1] == 0.0)     # and in the water
        again = plan.replan(start, 1)                                # still water, the same settings
        assert again.pass_straight_m == d
        check_straights(again, d)


@pytest.mark.parametrize("name", ["lawn", "close"])
def test_a_plan_in_a_current_meets_every_waypoint_over_ground(name):
    # The planner's choices are discrete, so its fixed point on the arrival times can cycle: a plan
    # made for the times of the plan before meets a waypoint where the water had carried it then,
    # not at its own time. Before the headings were held, 4 of these 6 plans missed a waypoint
    # over ground by 14 to 48 cm.
    from kbctrl.plan.planner import plan_course_in_current
    start, wps, _ = COURSES[name]
    for c in [(0.0, 0.05), (0.04, 0.0), (-0.05, 0.0)]:
        plan = plan_course_in_current(start, wps, KNIFEBOT, c, cusp_s=1.5)
        g = plan.ground_samples(0.005)
        for wp, s_wp in zip(plan.waypoints_m, plan.waypoint_s_m):
            j = min(int(np.searchsorted(g.s_m, s_wp - 1e-9)), len(g.s_m) - 1)
            assert math.hypot(g.x_m[j] - wp[0], g.y_m[j] - wp[1]) < 0.01, c
        # and the times are the path's own: each waypoint where the water has carried it by then
        t_wp = np.interp(plan.waypoint_s_m, g.s_m, g.t_s)
        assert np.allclose(t_wp, plan.waypoint_t_s, atol=0.1)


def test_heading_sets_fix_the_heading_at_a_waypoint():
    free = plan_course(ORIGIN, [(3.0, 0.0), (3.0, 3.0)], KNIFEBOT)
    fixed = plan_course(ORIGIN, [(3.0, 0.0), (3.0, 3.0)], KNIFEBOT,
                        heading_sets_rad=[[math.pi / 2], [math.pi / 2 + 2 * math.pi]])
    assert np.allclose(fixed.headings_rad, [math.pi / 2, math.pi / 2])
    assert fixed.time_s >= free.time_s - 1e-9            # a constraint on the search: never faster
    end = fixed.path.sample(0.01)
    assert end.heading_rad[-1] == pytest.approx(math.pi / 2, abs=1e-6)
    with pytest.raises(UserError, match="one non-empty set of finite headings per waypoint"):
        plan_course(ORIGIN, [(3.0, 0.0), (3.0, 3.0)], KNIFEBOT, heading_sets_rad=[[0.0]])
    with pytest.raises(UserError, match="one non-empty set"):
        plan_course(ORIGIN, [(3.0, 0.0)], KNIFEBOT, heading_sets_rad=[[]])


def _brute_force_with_straights(start, wps, lim, reverse, cusp, d, headings=4):
    """Every heading and direction of passing at every waypoint, and every direction class of every leg."""
    sets = heading_sets(start[:2], wps, headings, reverse)
    dirs = (1, -1) if reverse else (1,)
    speed = {1: lim.v_forward_m_s, -1: lim.v_reverse_m_s}
    states = [[(p, h) for p in dirs for h in hs] for hs in sets]
    n = len(wps)

    def poses(i, end):
        out = []
        for p, h in states[i]:
            t = p * np.array([math.cos(h), math.sin(h)])
            half = 0.0 if (end == "out" and i == n - 1) else d / 2
            xy = wps[i] + (half if end == "out" else -half) * t
            out.append((xy[0], xy[1], h))
        return np.array(out)
    froms = [np.array([start])] + [poses(i, "out") for i in range(n - 1)]
    legs = []
    for i in range(n):
        a, b = froms[i], poses(i, "in")
        t = fastest_legs(np.repeat(a, len(b), axis=0), np.tile(b, (len(a), 1)), lim, reverse, cusp_s=cusp,
                         by_ends=True).time_s
        legs.append(t.reshape(4, len(a), len(b)))
    back = [np.array([p < 0 for p, _ in st]) for st in states]
    straight = [np.array([(d / 2 if i == n - 1 else d) / speed[p] for p, _ in st]) for i, st in enumerate(states)]
    best = math.inf
    for c in np.ndindex(*(4,) * n):
        total = legs[0][c[0], 0] + straight[0] + cusp * (back[0] != (c[0] % 2 == 1))
        for i in range(1, n):
            prev = total[..., None] + cusp * (back[i - 1] != (c[i] // 2 == 1))[..., None]
            arrive = legs[i][c[i]] + straight[i] + cusp * (back[i] != (c[i] % 2 == 1))
            total = (prev + arrive).min(axis=0)
        best = min(best, float(total.min()))
    return best


def test_dynamic_programming_with_straights_equals_brute_force():
    start, wps = (0.0, 0.0, 0.3), np.array([(2.0, 1.0), (2.5, -1.5), (0.0, -2.0)])
    for reverse, cusp in ((False, 0.0), (True, 0.0), (True, 4.0)):
        plan = plan_course(start, wps, KNIFEBOT, headings=4, reverse=reverse, cusp_s=cusp, pass_straight_m=0.7)
        assert plan.cost_s == pytest.approx(_brute_force_with_straights(start, wps, KNIFEBOT, reverse, cusp, 0.7),
                                            rel=1e-12), (reverse, cusp)
        check_straights(plan, 0.7)
    close = np.array([(0.6, 0.9), (-0.5, 0.4), (0.4, -0.8)])
    plan = plan_course(start, close, KNIFEBOT, headings=4, cusp_s=6.0, pass_straight_m=0.5)
    assert plan.cost_s == pytest.approx(_brute_force_with_straights(start, close, KNIFEBOT, True, 6.0, 0.5), rel=1e-12)


def test_a_bad_straight_is_refused():
    for d in (-0.1, math.inf, math.nan):
        with pytest.raises(UserError):
            plan_course(ORIGIN, [(1.0, 1.0)], KNIFEBOT, pass_straight_m=d)


# ---- passing off centre (pass_within_m, offset_sets_m)

def _at_waypoints(plan, ds=0.005):
    """The path's point where it passes each waypoint (at waypoint_s_m), over ground."""
    g = plan.ground_samples(ds)
    j = np.minimum(np.searchsorted(g.s_m, plan.waypoint_s_m - 1e-9), len(g.s_m) - 1)
    return np.c_[g.x_m[j], g.y_m[j]]


def test_a_waypoint_to_one_side_is_passed_on_the_straight_ahead():
    # Straight ahead (north) 3 m and 0.2 m to starboard (east), heading held north: through the
    # centre the path must jink (an S of two arcs); 0.2 m off centre it is the straight, 3 m at 0.14 m/s.
    wp = [(3.0, 0.2)]
    centre = plan_course(ORIGIN, wp, KNIFEBOT, heading_sets_rad=[[0.0]])
    off = plan_course(ORIGIN, wp, KNIFEBOT, heading_sets_rad=[[0.0]], pass_within_m=0.2)
    assert off.path.word == "S+"                                     # one straight, forwards
    assert off.time_s == pytest.approx(3.0 / 0.14, rel=1e-9)
    assert centre.path.word != "S+" and centre.time_s > off.time_s + 0.04   # an R then an L, 0.05 s longer
    assert off.pass_offsets_m.tolist() == [-0.2]                       # to port of the heading
    assert np.allclose(off.pass_points_m, [(3.0, 0.0)])
    assert np.allclose(_at_waypoints(off), off.pass_points_m, atol=1e-9)
    assert np.allclose(off.pass_within_m, [0.2])
    assert centre.pass_offsets_m is None and np.allclose(centre.pass_points_m, wp)


def test_offsets_searched_with_headings_are_the_brute_force_minimum():
    # Every (heading, offset) pair at every waypoint, summed leg by leg over every combination.
    import itertools
    start, wps = (0.0, 0.0, 0.4), [(1.2, 0.4), (1.0, 1.6), (-0.2, 1.1)]
    offs = [[-0.3, 0.0, 0.3], [-0.1, 0.2], [0.0, 0.25]]
    for reverse in (False, True):
        plan = plan_course(start, wps, KNIFEBOT, headings=4, reverse=reverse, offset_sets_m=offs)
        sets = heading_sets(start[:2], wps, 4, reverse)
        cands = []
        for w, hs, os_ in zip(wps, sets, offs):
            cands.append(np.array([(w[0] - o * math.sin(h), w[1] + o * math.cos(h), h) for h in hs for o in os_]))
        legs, prev = [], np.array([start])
        for c in cands:
            S, G = np.repeat(prev, len(c), axis=0), np.tile(c, (len(prev), 1))
            legs.append(fastest_legs(S, G, KNIFEBOT, reverse).time_s.reshape(len(prev), len(c)))
            prev = c
        best = min(legs[0][0, a] + legs[1][a, b] + legs[2][b, c]
                   for a, b, c in itertools.product(*(range(len(c)) for c in cands)))
        assert plan.time_s == pytest.approx(best, rel=1e-9), reverse
        for o, allowed in zip(plan.pass_offsets_m, offs):
            assert o in allowed


@pytest.mark.parametrize("name", ["square", "close", "zig"])
def test_passing_within_a_radius_is_never_worse_and_stays_within_it(name):
    start, wps, lim = COURSES[name]
    r = np.array([0.1, 0.2, 0.15, 0.05][:len(wps)])
    centre = plan_course(start, wps, lim, cusp_s=1.5)
    off = plan_course(start, wps, lim, cusp_s=1.5, pass_within_m=r)
    assert off.cost_s <= centre.cost_s + 1e-9                      # the centre plan is among its candidates
    assert np.all(np.abs(off.pass_offsets_m) <= r + 1e-12)
    assert np.all(np.hypot(*(off.pass_points_m - np.asarray(wps)).T) <= r + 1e-12)
    assert np.allclose(_at_waypoints(off), off.pass_points_m, atol=1e-9)
    again = off.replan(start, 1)                                   # the same settings, the waypoints left
    assert np.allclose(again.pass_within_m, r[1:])


def test_a_plan_in_a_current_meets_its_off_centre_passes_over_ground():
    from kbctrl.plan.planner import plan_course_in_current
    start, wps, _ = COURSES["close"]
    for c in [(0.0, 0.05), (-0.05, 0.0)]:
        plan = plan_course_in_current(start, wps, KNIFEBOT, c, cusp_s=1.5, pass_within_m=0.12)
        assert np.all(np.abs(plan.pass_offsets_m) <= 0.12 + 1e-12)
        assert np.allclose(plan.waypoints_m, wps)                  # the ground waypoints, not the moved ones
        assert np.max(np.hypot(*(_at_waypoints(plan) - plan.pass_points_m).T)) < 0.01, c


def test_bad_pass_within_is_refused():
    for bad in (-0.1, math.inf, [0.1, 0.2]):
        with pytest.raises(UserError, match="pass_within_m must be one finite distance"):
            plan_course(ORIGIN, [(3.0, 0.0), (3.0, 3.0), (0.0, 3.0)], KNIFEBOT, pass_within_m=bad)
    with pytest.raises(UserError, match="one non-empty set of finite offsets per waypoint"):
        plan_course(ORIGIN, [(3.0, 0.0), (3.0, 3.0)], KNIFEBOT, offset_sets_m=[[0.0], []])
