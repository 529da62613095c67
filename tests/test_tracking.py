"""The MPC on a planned path: stage references by hand, cusps, missed waypoints re-approached, backing up."""
import math

import numpy as np
import pytest

from kbctrl.errors import ConfigError
from kbctrl.model.geometry import cross_track
from kbctrl.model.params import load_params
from kbctrl.mpc import guidance as G
from kbctrl.mpc.course import Course, load_course
from kbctrl.mpc.mission import run_mission
from kbctrl.mpc.nmpc import MPCSettings, PathMPC, load_mpc_settings
from kbctrl.mpc.tracking import WAYPOINT_CUSP_TOL_M, PlanGuidance, TrackingSettings
from kbctrl.plan.turning import TurnLimits

LIMITS = TurnLimits(r_forward_m=1.5, r_reverse_m=1.5, v_forward_m_s=0.14, v_reverse_m_s=0.084)


def _guidance(waypoints, start=(0.0, 0.0), psi_deg=0.0, radius=0.3, **kw):
    course = Course.from_waypoints(waypoints, start=start, start_psi_deg=psi_deg, acceptance_radius_m=radius)
    return PlanGuidance(course, LIMITS, 0.14, TrackingSettings(**kw))


def test_straight_ahead_references_by_hand():
    g = _guidance([[5.0, 0.0]])
    # predicted positions beside a straight plan north along y = 0
    xy = np.array([[0.0, 0.0], [0.5, 0.2], [1.0, -0.3], [1.5, 0.1]])
    st = g.stage_params(xy, xy[0], 0.0)
    assert g.plan is not None and g.plan.path.reverse_length_m == 0.0
    np.testing.assert_allclose(st[:, G.TX], 1.0, atol=1e-9)
    np.testing.assert_allclose(st[:, G.TY], 0.0, atol=1e-9)
    # each stage projects to the nearest path point (to the sample spacing), so its cross-track
    # error is the lateral offset, + to the right (east)
    np.testing.assert_allclose(st[:, G.P0X], xy[:, 0], atol=0.026)
    e = cross_track(st[:, G.P0X], st[:, G.P0Y], st[:, G.TX], st[:, G.TY], xy[:, 0], xy[:, 1])
    np.testing.assert_allclose(e, xy[:, 1], atol=1e-9)
    assert np.all(st[:, G.DIR] == 1.0) and np.all(st[:, G.U_SCALE] == 1.0)
    assert np.all(st[:, G.M_LOS] == 1.0) and np.all(st[:, G.W_CTE] == g.settings.cross_track_scale)


def test_straight_astern_backs_up():
    g = _guidance([[-2.0, 0.0], [-4.0, 0.0]])
    xy = np.array([[0.0, 0.0], [-0.3, 0.0], [-0.6, 0.05]])
    st = g.stage_params(xy, xy[0], 0.0)
    assert g.plan is not None
    assert g.plan.path.reverse_length_m == pytest.approx(4.0, abs=1e-6) and g.plan.path.n_cusps == 0
    # reversing: the course over ground points south, the vessel north (DIR -1), at the reverse speed
    np.testing.assert_allclose(st[:, G.TX], -1.0, atol=1e-9)
    assert np.all(st[:, G.DIR] == -1.0)
    np.testing.assert_allclose(st[:, G.U_SCALE], -0.084 / 0.14)


def test_speed_references_are_the_plan_s_own_and_slow_to_the_approach_speed_near_the_waypoint():
    fast = TurnLimits(r_forward_m=1.5, r_reverse_m=1.5, v_forward_m_s=0.20, v_reverse_m_s=0.084)
    course = Course.from_waypoints([[3.0, 0.0], [6.0, 0.0]], start=(0.0, 0.0), acceptance_radius_m=0.3)
    g = PlanGuidance(course, fast, 0.14, TrackingSettings(approach_speed_m_s=0.14, waypoint_focus_m=0.6))
    xs = np.arange(0.0, 4.01, 0.2)                      # stages along the straight, through waypoint 0 at x = 3
    st = g.stage_params(np.column_stack([xs, np.zeros_like(xs)]), np.zeros(2), 0.0)
    near = np.abs(xs - 3.0) < 0.65 - 0.03   # within the approach zone, radius 0.3 + 0.35 m (to the sample spacing)
    far = np.abs(xs - 3.0) > 0.65 + 0.03
    np.testing.assert_allclose(st[near, G.U_SCALE], 1.0)           # 0.14 / u_ref
    np.testing.assert_allclose(st[far, G.U_SCALE], 0.20 / 0.14)    # the plan's speed / u_ref
    # no approach speed: the plan's speed throughout
    g0 = PlanGuidance(course, fast, 0.14, TrackingSettings())
    st0 = g0.stage_params(np.column_stack([xs, np.zeros_like(xs)]), np.zeros(2), 0.0)
    np.testing.assert_allclose(st0[:, G.U_SCALE], 0.20 / 0.14)


def test_near_the_active_waypoint_the_line_of_sight_looks_shorter_and_steers_back_harder():
    course = Course.from_waypoints([[3.0, 0.0], [6.0, 0.0]], start=(0.0, 0.0), acceptance_radius_m=0.3)
    xs = np.arange(0.0, 4.01, 0.2)
    xy = np.column_stack([xs, np.full_like(xs, 0.3)])   # stages 0.3 m east of the straight plan north
    st = {}
    for look in (0.0, 1.2):
        g = PlanGuidance(course, LIMITS, 0.14, TrackingSettings(waypoint_focus_m=0.6, waypoint_lookahead_m=look))
        st[look] = g.stage_params(xy, np.zeros(2), 0.0)
    near = np.abs(xs - 3.0) < 0.6 - 0.03   # within waypoint_focus_m of waypoint 0 along the path
    far = np.abs(xs - 3.0) > 0.6 + 0.03
    np.testing.assert_allclose(st[0.0][:, G.LOOK], 2.5)          # off: the plan's lookahead throughout
    np.testing.assert_allclose(st[1.2][near, G.LOOK], 1.2)
    np.testing.assert_allclose(st[1.2][far, G.LOOK], 2.5)
    # the course the line of sight asks for, back towards the path: atan(e / lookahead) to the west
    for look, rows in ((1.2, near), (2.5, far)):
        p = st[1.2][rows]
        n, e, cte = G.los_direction(p[:, G.P0X], p[:, G.P0Y], p[:, G.TX], p[:, G.TY], xy[rows, 0], xy[rows, 1],
                                    p[:, G.LOOK])
        np.testing.assert_allclose(cte, 0.3, atol=1e-9)
        np.testing.assert_allclose(np.degrees(np.arctan2(-e, n)), np.degrees(np.arctan(0.3 / look)), atol=1e-9)
    with pytest.raises(ConfigError, match="plan_waypoint_lookahead_m"):
        load_mpc_settings(overrides={"plan_waypoint_lookahead_m": -1.0})


def test_plan_limits_sail_at_the_plan_speed_and_refuse_one_beyond_f_max(params):
    from kbctrl.errors import UserError
    from kbctrl.sim.steady import steady_state
    st = load_mpc_settings(params=params)
    lim = st.plan_limits(params)
    assert lim.v_forward_m_s == st.plan_speed_m_s
    top = st.f_max_hz * steady_state(params, (1.0, 0.0, 0.0), "paper").u
    assert st.plan_speed_m_s < top
    with pytest.raises(UserError, match="plan_speed_m_s"):
        st.replace(plan_speed_m_s=1.05 * top).plan_limits(params)


def test_the_plan_radius_allows_for_a_vessel_slow_to_turn_in(params):
    # plan_turn_in K: the forward radius at least K turn-in distances. At K = 2.55 the shipped
    # vessel (turn-in 0.77 m, radius 1.32 m) keeps the margin of 1.5; one with 1.4 times the mass
    # and 1.5 times the yaw inertia turns in over 1.14 m, at the same minimum radius, so its
    # plan's radii grow to K d, the backing radius by the same factor.
    from kbctrl.sim.steady import min_turn_radius, turn_in_distance_m
    st = load_mpc_settings(params=params).replace(plan_turn_margin=1.5, plan_turn_in=2.55)
    r_min = min_turn_radius(params, st.alpha_max_deg)
    assert st.plan_margin(params) == 1.5
    assert st.plan_limits(params).r_forward_m == pytest.approx(1.5 * r_min)
    heavy = params.replace(m_kg=3.6, i_z_kg_m2=0.07)
    d = turn_in_distance_m(heavy, st.alpha_max_deg)
    assert 1.1 < d < 1.2
    lim = st.plan_limits(heavy)
    assert lim.r_forward_m == pytest.approx(2.55 * d, rel=1e-9)
    assert lim.r_reverse_m / lim.r_forward_m == pytest.approx(st.replace(plan_turn_in=0.0).plan_limits(heavy)
                                                              .r_reverse_m / (1.5 * r_min), rel=1e-9)
    assert st.replace(plan_turn_in=0.0).plan_margin(heavy) == 1.5
    # the coupled fidelity is directionally unstable at the straight run: no turn-in rule there
    assert st.plan_margin(heavy, "coupled") == 1.5
    with pytest.raises(ConfigError, match="plan_turn_in"):
        load_mpc_settings(overrides={"plan_turn_in": -1.0})


def test_the_default_settings_steer_a_slower_vessel(params):
    # A vessel with a quarter of the thrust coefficient swims 0.175 m/s at 3 Hz, below the shipped
    # plan speed: the shipped settings are fitted to it when loaded (plan at 0.8 of that speed, the
    # approach speed no faster), with a warning, and the default MPC runs the course; the same
    # speed asked for by the user is refused.
    import dataclasses

    from kbctrl.errors import UserError
    from kbctrl.sim.steady import steady_state
    slow = dataclasses.replace(params, c_t=0.25 * params.c_t)
    with pytest.warns(UserWarning, match="plan_speed_m_s.*exceeds.*planning at"):
        st = load_mpc_settings(params=slow)
    top = steady_state(slow, (3.0, 0.0, 0.0)).u
    assert 0.17 < top < load_mpc_settings().plan_speed_m_s
    assert st.plan_speed_m_s == pytest.approx(0.8 * top)
    assert st.plan_approach_speed_m_s <= st.plan_speed_m_s
    res = run_mission(slow, load_course("close"), st)
    s = res.summary()
    assert s["finished"] and s["solver_failures"] == 0
    assert res.plans[0].limits.v_forward_m_s == pytest.approx(0.8 * top)
    with pytest.raises(UserError, match="plan_speed_m_s"):
        load_mpc_settings(params=slow, overrides={"plan_speed_m_s": 0.20}).plan_limits(slow)


def _forward_then_back(**kw):
    """Guidance on a plan 1 m forwards to a cusp (no waypoint there), then 3 m back."""
    g = _guidance([[-2.0, 0.0], [-4.0, 0.0]], **kw)
    g.stage_params(np.zeros((2, 2)), np.zeros(2), 0.0)
    from kbctrl.plan.path import Path, Segment
    from kbctrl.plan.planner import CoursePlan
    path = Path((0.0, 0.0, 0.0), (Segment("S", 1.0, 1), Segment("S", 3.0, -1)), LIMITS)
    g.plan = CoursePlan(path, (0.0, 0.0, 0.0), np.array([[-2.0, 0.0]]), np.zeros(1), np.array([4.0]),
                        np.array([path.time_s]), 0.0, 36, True)
    sm = g.plan.path.sample(0.05)
    g._take_samples(sm)
    g._cusp_wp = np.full(len(g._leg_end), -1)
    g._wp_j = np.array([len(sm.s_m) - 1])
    g._j = 0
    return g


def test_stages_cross_a_cusp_only_when_they_reach_it():
    g = _forward_then_back()
    tol = g.settings.cusp_tolerance_m
    short = np.array([[0.0, 0.0], [0.5, 0.0], [1.0 - 2 * tol, 0.0]])
    st = g.stage_params(short, short[0], 0.0)
    assert np.all(st[:, G.DIR] == 1.0)
    over = np.array([[0.0, 0.0], [0.5, 0.0], [1.0 - 0.5 * tol, 0.0], [0.9, 0.0], [0.5, 0.0]])
    st = g.stage_params(over, over[0], 0.0)
    assert list(st[:, G.DIR]) == [1.0, 1.0, 1.0, -1.0, -1.0]
    # after the cusp the stages follow the backward leg: course south, vessel pointing north
    np.testing.assert_allclose(st[3:, G.TX], -1.0, atol=1e-9)


def test_a_cusp_the_stages_came_to_holds_at_the_next_sample():
    tol = TrackingSettings().cusp_tolerance_m

    def stages(g, xs):
        xy = np.column_stack([xs, np.zeros(len(xs))])
        return list(g.stage_params(xy, xy[0], 0.0)[:, G.DIR])
    for hold in (True, False):
        g = _forward_then_back(cusp_hold=hold)
        # stage 2 comes within the tolerance of the cusp: stage 3 follows the leg back
        assert stages(g, [0.0, 0.5, 1.0 - 0.5 * tol, 0.9]) == [1.0, 1.0, 1.0, -1.0]
        # a sample on, the plan braked: the stage a sample earlier than the one that turned, now 1.5
        # tolerances short of the cusp, is held there (the stages after it go back); without the
        # hold the references sail on to the cusp
        after = stages(g, [0.1, 0.6, 1.0 - 1.5 * tol, 1.0 - 1.4 * tol])
        assert after == ([1.0, 1.0, 1.0, -1.0] if hold else [1.0, 1.0, 1.0, 1.0])
    # held only within twice the tolerance, and only from the stage that turned on: a stage that
    # is short by more, or an earlier one, does not turn
    g = _forward_then_back()
    stages(g, [0.0, 0.5, 1.0 - 0.5 * tol, 0.9])
    assert stages(g, [0.1, 0.6, 1.0 - 2.5 * tol, 1.0 - 2.4 * tol]) == [1.0] * 4
    g = _forward_then_back()
    stages(g, [0.0, 0.5, 1.0 - 0.5 * tol, 0.9])
    assert stages(g, [0.1, 1.0 - 1.5 * tol, 0.5, 0.5]) == [1.0] * 4


def test_a_missed_waypoint_is_re_approached_by_a_new_plan():
    g = _guidance([[4.0, 0.0], [8.0, 0.0]], radius=0.3)
    g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
    # the vessel runs 0.45 m abeam of the plan: outside the first circle, not yet off the path
    t = 0.0
    for x in np.arange(0.0, 5.6, 0.1):
        p = np.array([x, 0.45])
        g.progress.update(t, p, t + 1.0, p)
        g.stage_params(p[None, :], p, 0.0, t_s=t)
        t += 1.0
    assert g.progress.active == 0 and g.missed_approaches == 1
    assert [e.reason for e in g.events] == ["start", "missed waypoint 0"]
    assert g.events[1].from_waypoint == 0
    # ... planned from where the vessel was once it was radius + replan distance (0.9 m) past it,
    # through the missed waypoint again
    assert g.plan is not None
    np.testing.assert_allclose(g.plan.start[:2], [4.0 + 0.9, 0.45], atol=0.11)
    np.testing.assert_allclose(g.plan.waypoints_m[0], [4.0, 0.0])


def test_astern_course_backs_up_with_the_mpc(params):
    settings = load_mpc_settings(params=params).replace(guidance="plan")
    course = load_course("astern")
    res = run_mission(params, course, settings)
    s = res.summary()
    assert s["finished"] and s["replans"] == 0
    # it backed all the way (f < 0 once under way) and never turned round
    f = res.log_inputs[:, 0]
    assert np.mean(f[10:] < 0) > 0.95
    assert np.max(np.abs(res.trajectory.states[:, 2])) < math.radians(15)
    # the plan's own estimate and the sailed time agree to within the start-up; the straight
    # speed is linear in f (thrust and drag both go as the square), 0.0839 m/s per Hz backing
    assert s["planned_time_s"] == pytest.approx(4.0 / (0.0839 * abs(settings.f_min_hz)), rel=0.02)
    assert s["time_s"] < 1.1 * s["planned_time_s"] + 5.0
    assert s["max_constraint_violation"] <= 1e-4


def test_planned_guidance_is_the_default_and_los_selectable(params):
    settings = load_mpc_settings(params=params)
    course = load_course("square")
    assert settings.guidance == "plan" == MPCSettings().guidance
    assert isinstance(PathMPC(params, settings, course).guidance, PlanGuidance)
    assert isinstance(PathMPC(params, settings.replace(guidance="los"), course).guidance, G.Guidance)


def test_a_plan_in_a_current_meets_the_waypoints_over_ground():
    from kbctrl.plan.planner import plan_course_in_current
    # with the current along the line the time is the distance over the ground speed
    ahead = plan_course_in_current((0.0, 0.0, 0.0), [[4.0, 0.0]], LIMITS, (0.05, 0.0))
    assert ahead.time_s == pytest.approx(4.0 / (0.14 + 0.05), rel=2e-3)
    # across a square, the ground path passes every waypoint where the water-frame plan meets it
    wps = np.array([[4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [0.0, 0.0]])
    plan = plan_course_in_current((0.0, 0.0, 0.0), wps, LIMITS, (0.0, 0.05))
    g = plan.ground_samples(0.01)
    for s_wp, (x, y) in zip(plan.waypoint_s_m, wps):
        j = np.searchsorted(g.s_m, s_wp - 1e-9)
        assert math.hypot(g.x_m[j] - x, g.y_m[j] - y) < 0.02
    # and the ground course is the direction of v d + c: swimming north at 0.14 in 0.05 east
    j0 = 1
    assert g.course_rad[j0] == pytest.approx(math.atan2(0.05, 0.14), abs=0.05)
    # the water-frame path itself is the still-water planner's kind of path (radii kept)
    assert plan.path.radius_m >= LIMITS.r_forward_m - 1e-9


def test_progress_margin_shrinks_the_circle_for_a_controller_on_an_estimate():
    from kbctrl.mpc.progress import WaypointProgress
    prog = WaypointProgress(np.array([[5.0, 0.0]]), np.array([0.3]), "circle", start_m=np.zeros(2))
    prog.margin_m = 0.1
    prog.update(0.0, [4.0, 0.25], 1.0, [6.0, 0.25])   # 0.25 m abeam: inside 0.3, outside 0.2
    assert not prog.finished
    prog.update(1.0, [4.0, 0.15], 2.0, [6.0, 0.15])
    assert prog.finished



def test_on_an_estimate_the_last_waypoint_counts_level_with_it_and_the_others_on_entering():
    """With a margin and final_gate, the last waypoint counts where the stretch crosses its gate (the
    perpendicular through it, within radius - margin), an earlier one where it enters the circle;
    without a margin (the truth, or a controller on it) both count on entering."""
    from kbctrl.mpc.progress import WaypointProgress
    wps, radii = np.array([[2.0, 0.0], [5.0, 0.0]]), np.array([0.3, 0.3])

    def times(margin, final_gate=True):
        prog = WaypointProgress(wps, radii, "circle", start_m=np.zeros(2), final_gate=final_gate)
        prog.margin_m = margin
        prog.update(0.0, [0.0, 0.1], 1.0, [6.0, 0.1])   # 0.1 m abeam of both, at 6 m/s
        return prog.reached_at_s

    r = 0.3 - 0.1
    entry = lambda c: (c - np.sqrt(r ** 2 - 0.1 ** 2)) / 6.0   # noqa: E731  entering the 0.2 m circle
    np.testing.assert_allclose(times(0.1), [entry(2.0), 5.0 / 6.0])
    np.testing.assert_allclose(times(0.1, final_gate=False), [entry(2.0), entry(5.0)])
    r = 0.3
    np.testing.assert_allclose(times(0.0), [entry(2.0), entry(5.0)])
    # level with it but outside radius - margin: not reached (a missed approach for the planner)
    prog = WaypointProgress(wps[1:], radii[1:], "circle", start_m=np.zeros(2), final_gate=True)
    prog.margin_m = 0.1
    prog.update(0.0, [4.0, 0.25], 1.0, [6.0, 0.25])
    assert not prog.finished
    # the shipped settings turn it on for the MPC's own progress
    s = load_mpc_settings()
    assert s.waypoint_final_gate
    mpc = PathMPC(load_params(), s, Course.from_waypoints(wps.tolist(), acceptance_radius_m=0.3))
    assert mpc.progress.final_gate

def _sail(g, xs, t=0.0):
    """The vessel at each x on the line y = 0 in turn, one sample (0.4 s) each; the last sample's stages."""
    for x in xs:
        p = np.array([x, 0.0])
        st = g.stage_params(p[None, :], p, 0.0, t_s=t)
        t += 0.4
    return st, t


@pytest.mark.parametrize("back_m, under", [(0.3, 0.3), (0.6, 0.45)])
def test_a_vessel_stopped_short_of_a_cusp_is_there_only_once_it_came_half_the_leg(monkeypatch, back_m, under):
    # A plan of three straights: 0.5 m ahead, back_m back, 2 m ahead. A vessel stopped short of a
    # cusp within twice the tolerance (0.4 m) counts as there, but stopped only once it has come
    # half its leg's way: stopped where a short backing leg begins (two cusps under 0.4 m apart),
    # it backs; backing off from the cusp (on the next leg's way), it is there at once.
    from kbctrl.mpc import tracking
    from kbctrl.plan.path import Path, Segment
    from kbctrl.plan.planner import CoursePlan
    path = Path((0.0, 0.0, 0.0), (Segment("S", 0.5, 1), Segment("S", back_m, -1), Segment("S", 2.0, 1)), LIMITS)
    end = 0.5 - back_m + 2.0
    plan = CoursePlan(path=path, start=(0.0, 0.0, 0.0), waypoints_m=np.array([[end, 0.0]]),
                      headings_rad=np.zeros(1), waypoint_s_m=np.array([path.length_m]),
                      waypoint_t_s=np.array([path.time_s]), plan_s=0.0, n_headings=36, reverse=True)
    monkeypatch.setattr(tracking, "plan_course_in_current", lambda *a, **k: plan)
    g = _guidance([[end, 0.0]], radius=0.3)
    # on to 0.1 m short of the first cusp (within its tolerance: at it), then stopped there
    st, t = _sail(g, (0.0, 0.1, 0.2, 0.3, 0.35, 0.4, 0.4, 0.4, 0.4))
    assert g.samples.leg[g._j] == 1 and st[0, G.DIR] == -1.0
    # backed under half the leg and stopped: still backing, 0.21 and 0.33 m short of its end
    st, t = _sail(g, (0.5 - under * back_m,) * 3, t)
    assert g.samples.leg[g._j] == 1 and st[0, G.DIR] == -1.0
    # backed over half of it and stopped, within twice the tolerance of its end: at the cusp
    st, t = _sail(g, (0.5 - 0.55 * back_m,) * 3, t)
    assert g.samples.leg[g._j] == 2 and st[0, G.DIR] == 1.0
    assert [e.reason for e in g.events] == ["start"]
    # a plan whose first leg, 0.3 m ahead, sets off against a vessel backing at 0.125 m/s (over a
    # quarter of the forward speed) before 2 m astern: the vessel backing on is past the stub at once
    stub = Path((0.0, 0.0, 0.0), (Segment("S", 0.3, 1), Segment("S", 2.0, -1)), LIMITS)
    first = CoursePlan(path=stub, start=(0.0, 0.0, 0.0), waypoints_m=np.array([[-1.7, 0.0]]),
                       headings_rad=np.zeros(1), waypoint_s_m=np.array([stub.length_m]),
                       waypoint_t_s=np.array([stub.time_s]), plan_s=0.0, n_headings=36, reverse=True)
    monkeypatch.setattr(tracking, "plan_course_in_current", lambda *a, **k: first)
    h = _guidance([[-1.7, 0.0]], radius=0.3)
    st, t = _sail(h, (0.0,))
    assert h.samples.leg[h._j] == 0 and st[0, G.DIR] == 1.0
    st, t = _sail(h, (-0.05,), t)
    assert h.samples.leg[h._j] == 1 and st[0, G.DIR] == -1.0
    # ... but stopped there, it sails the stub
    k = _guidance([[-1.7, 0.0]], radius=0.3)
    st, t = _sail(k, (0.0, 0.0, 0.0))
    assert k.samples.leg[k._j] == 0 and st[0, G.DIR] == 1.0


def test_a_waypoint_reached_early_is_replanned_only_for_a_faster_plan():
    # The rest of the plan's objective from a sample: its time from there and the cusps ahead.
    g = _guidance([[-1.0, 0.0], [-1.0, 1.5]], cusp_s=1.5)
    g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
    assert g.plan is not None
    assert g._rest_cost_s(0) == pytest.approx(g.plan.cost_s)
    assert g._rest_cost_s(len(g.samples.s_m) - 1) == pytest.approx(0.0, abs=1e-9)

    # On a straight through both waypoints, the first counted 2.5 m short of where the path
    # gets to it: the plan from there is the same straight, no faster than the rest of the plan,
    # so the plan stays (no event), and the check does not plan again at the next samples.
    g = _guidance([[4.0, 0.0], [8.0, 0.0]], radius=0.3)
    g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
    plan = g.plan
    g.progress.update(0.0, np.array([1.5, 0.0]), 1.0, np.array([4.0, 0.0]))
    assert g.active == 1
    for t in (1.0, 1.4, 1.8):
        p = np.array([1.5 + 0.14 * (t - 1.0), 0.0])
        g.stage_params(p[None, :], p, 0.0, t_s=t)
    assert g.plan is plan and [e.reason for e in g.events] == ["start"] and g.kept_plans == 1
    # the kept plan's planning time is counted with the plans' (the controller's step leaves it out)
    assert g.planning_s > sum(e.plan_s for e in g.events) > 0.0

    # A detour: the plan runs 3 m north to waypoint 0 and turns east to waypoint 1. Counted from
    # 1 m along, the plan from there turns at once, faster than the detour, and is taken.
    g = _guidance([[3.0, 0.0], [3.0, 3.0]], radius=0.3)
    g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
    g.progress.update(0.0, np.array([1.0, 0.0]), 1.0, np.array([3.0, 0.0]))
    p = np.array([1.0, 0.0])
    j = int(np.argmin(np.hypot(g.samples.x_m - 1.0, g.samples.y_m)))
    rest = g._rest_cost_s(j)
    g.stage_params(p[None, :], p, 0.0, t_s=1.0)
    assert [e.reason for e in g.events] == ["start", "waypoint 0 reached early"] and g.kept_plans == 0
    assert g.plan.cost_s < rest


def test_a_replan_under_way_charges_setting_off_against_the_motion_only_when_asked():
    # The vessel's surge through the water as a fraction of the plan's speed that way, clipped.
    g = _guidance([[-2.0, 0.0], [-4.0, 0.0]], cusp_s=1.5, start_motion=True)
    for u, sd in ((0.1, 0.1 / 0.14), (0.3, 1.0), (-0.042, -0.5), (-0.2, -1.0), (0.0, 0.0), (math.nan, 0.0)):
        g.surge_m_s = u
        assert g._start_direction() == pytest.approx(sd)
    # swimming forwards at the plan's speed, the plan backing to the waypoints astern starts with a cusp
    g.surge_m_s = 0.14
    g.replan(0.0, np.zeros(3), "start")
    assert g.plan.start_direction == 1.0 and g.plan.cost_s == pytest.approx(g.plan.time_s + 1.5)
    off = _guidance([[-2.0, 0.0], [-4.0, 0.0]], cusp_s=1.5)
    off.surge_m_s = 0.14
    assert off._start_direction() == 0.0


def test_a_vessel_falling_behind_its_plan_is_replanned_and_then_planned_forwards():
    # Two waypoints astern: the plan backs. A vessel that creeps at 10 % of the backing speed
    # (under lag_fraction 25 %) gets a new plan after lag_s, not only after the stall time.
    g = _guidance([[-2.0, 0.0], [-4.0, 0.0]], lag_fraction=0.25, lag_s=8.0, forward_after=3)
    p = np.zeros(2)
    g.stage_params(p[None, :], p, 0.0, t_s=0.0)
    assert g.plan is not None and g.plan.path.reverse_length_m > 0
    t = 0.0
    while len(g.events) < 5 and t < 200.0:
        t += 0.4
        p = p + np.array([-0.1 * 0.084 * 0.4, 0.0])
        g.stage_params(p[None, :], p, 0.0, t_s=t)
    reasons = [e.reason for e in g.events]
    assert reasons[0] == "start" and all(r.startswith("behind the plan") for r in reasons[1:])
    gaps = np.diff([e.t_s for e in g.events])
    assert np.all(gaps >= 8.0 - 1e-9) and gaps[0] < g.settings.stall_s      # one window each, before the stall rule
    # the first two replans may back again; from the third stuck replan on, only forwards
    assert g.plans[3].path.reverse_length_m == 0.0 and g.plans[4].path.reverse_length_m == 0.0
    # and for the rest of the course: past the first waypoint, the next one straight astern is
    # still planned forwards (a fresh guidance there backs straight to it)
    g.progress.update(t, p, t + 0.4, np.array([-2.0, 0.0]))
    assert g.active == 1
    g.replan(t + 0.4, np.array([-2.0, 0.0, 0.0]), "off the path")
    assert g.plan.path.reverse_length_m == 0.0
    fresh = _guidance([[-2.0, 0.0]], start=(0.0, 0.0))
    fresh.replan(0.0, np.array([0.0, 0.0, 0.0]), "start")
    assert fresh.plan.path.reverse_length_m == pytest.approx(2.0, abs=1e-6)
    # moving at the plan's speed trips nothing
    h = _guidance([[4.0, 0.0]], lag_fraction=0.25, lag_s=8.0)
    for k in range(60):
        q = np.array([0.14 * 0.4 * k, 0.0])
        h.stage_params(q[None, :], q, 0.0, t_s=0.4 * k)
    assert [e.reason for e in h.events] == ["start"]


def test_stuck_by_waypoints_inside_the_turning_circle_the_vessel_keeps_backing():
    # Waypoints 0.4 and 0.8 m abeam, inside the turning circle: forwards only they cost a loop, over
    # forward_only_ratio times the plan that backs, so the stuck replans keep the backing plan;
    # with the ratio 0 the third one plans forwards only, as for the waypoints astern above.
    def stuck(**kw):
        g = _guidance([[0.0, 0.4], [0.0, 0.8]], lag_fraction=0.25, lag_s=8.0, forward_after=3, **kw)
        p = np.zeros(2)
        g.stage_params(p[None, :], p, 0.0, t_s=0.0)
        t = 0.0
        while len(g.events) < 5 and t < 200.0:
            t += 0.4
            g.stage_params(p[None, :], p, 0.0, t_s=t)    # not moving at all
        assert [e.reason[:15] for e in g.events[1:]] == ["behind the plan"] * 4
        return g
    keep, forwards = stuck(), stuck(forward_only_ratio=0.0)
    assert all(p.reverse_length_m > 0.0 for p in keep.plans)
    assert forwards.plans[3].reverse_length_m == 0.0 == forwards.plans[4].reverse_length_m
    assert forwards.plans[3].time_s > 3.0 * keep.plans[3].time_s


def test_the_vessel_turns_its_wave_at_a_cusp_on_a_waypoint_only_once_it_has_the_waypoint():
    # Forwards 2 m to a waypoint (radius 0.05 m) on the cusp, then 3 m back to the next one.
    g = _guidance([[2.0, 0.0], [-1.0, 0.0]], radius=0.05)
    g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
    assert g.plan is not None and g.plan.path.n_cusps == 1
    cusp = int(g._leg_end[0])
    assert g._cusp_wp[0] == 0 and np.allclose(g._xy[cusp], [2.0, 0.0], atol=1e-6)
    tol = g.settings.cusp_tolerance_m
    # 0.1 m short: within the cusp tolerance, outside the waypoint's circle: still forwards
    p = np.array([2.0 - 0.5 * tol, 0.0])
    g.progress.update(0.0, np.zeros(2), 1.0, p)
    st = g.stage_params(np.array([p, p, p]), p, 0.0, t_s=1.0)
    assert g.active == 0 and list(st[:, G.DIR]) == [1.0, 1.0, 1.0]
    # the predicted stages there stay on the arriving leg too (the plan sails to the waypoint, not
    # to 0.2 m short of it); a stage predicted past the cusp, or within WAYPOINT_CUSP_TOL_M of it,
    # has come to it, and the stages after it turn (so the plan brakes at the cusp)
    for at in (2.0 + 0.05, 2.0 - 0.5 * WAYPOINT_CUSP_TOL_M):
        q = np.array([at, 0.0])
        st = g.stage_params(np.array([p, q, q]), p, 0.0, t_s=1.0)
        assert g.active == 0 and list(st[:, G.DIR]) == [1.0, 1.0, -1.0]
    # ... and once the vessel has the waypoint, it reverses at the tolerance as at any cusp
    q = np.array([2.0 - 0.02, 0.0])
    g.progress.update(1.0, p, 2.0, q)
    st = g.stage_params(np.array([q, q]), q, 0.0, t_s=2.0)
    assert g.active == 1 and st[0, G.DIR] == -1.0


def test_a_vessel_at_a_cusp_with_its_heading_off_the_plan_s_is_replanned_from_its_pose():
    # Forwards 2 m to a waypoint on the cusp, then 3 m back to the next; the vessel comes to the
    # cusp (the waypoint's) turned by 20 deg, or by 5.
    def at_cusp(psi_deg, tol_deg):
        g = _guidance([[2.0, 0.0], [-1.0, 0.0]], radius=0.05, cusp_replan_deg=tol_deg)
        g.stage_params(np.zeros((1, 2)), np.zeros(2), 0.0)
        assert g.plan is not None and g.plan.path.n_cusps == 1
        q = np.array([2.0 - 0.01, 0.0])
        g.progress.update(0.0, np.zeros(2), 20.0, q)
        assert g.active == 1
        g.stage_params(np.array([q, q]), q, math.radians(psi_deg), t_s=20.0)
        return g
    g = at_cusp(20.0, 10.0)
    assert [e.reason for e in g.events] == ["start", "at a cusp 20 deg off the plan's heading"]
    np.testing.assert_allclose(g.plan.start, [1.99, 0.0, math.radians(20.0)], atol=1e-12)
    assert g.events[-1].from_waypoint == 1
    # within the tolerance, or with the rule off, the plan goes on over its cusp
    for psi_deg, tol_deg in ((5.0, 10.0), (20.0, 0.0)):
        g = at_cusp(psi_deg, tol_deg)
        assert [e.reason for e in g.events] == ["start"]
        assert g.samples.direction[g._j] == -1


def test_a_finished_course_is_not_replanned():
    # Once the last waypoint is reached nothing is left to plan for: no replan (counted in
    # `replans`) on the way out of the mission's last sample, however far off the path.
    g = _guidance([[2.0, 0.0], [4.0, 0.0]])
    xy = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]])
    g.stage_params(xy, xy[0], 0.0, t_s=0.0)
    g.progress.update(0.0, (0.0, 0.0), 30.0, (4.0, 0.0))
    assert g.progress.finished
    far = xy + np.array([0.0, 3.0])
    for t in (30.0, 30.4, 60.0):
        g.stage_params(far, far[0], 0.0, t_s=t)
    assert [e.reason for e in g.events] == ["start"]
    # unfinished, the same position replans
    g2 = _guidance([[2.0, 0.0], [4.0, 0.0]])
    g2.stage_params(xy, xy[0], 0.0, t_s=0.0)
    g2.stage_params(far, far[0], 0.0, t_s=0.4)
    assert len(g2.events) == 2 and g2.events[1].reason.startswith("off the path")



@pytest.mark.parametrize("name", ["astern", "tank_uturn", "slalom", "inside"])
def test_the_compiled_projection_is_the_python_one(params, name, monkeypatch):
    """Both ways at every sample of a course sailed with cusps: the C projection and stage table
    (projection.c) give Python's references and held cusp bit for bit, and the vessel's own
    projection the same sample; cusps are crossed and held on the way."""
    import kbctrl.mpc.tracking as T

    assert T._projection_library() is not None   # gcc is there (else the Python one runs alone)
    refs, vessel = T.PlanGuidance._stage_refs, T.PlanGuidance._project_vessel
    compared, crossing, held = [0], [], []

    def python(self, fn, *a):
        self.native_projection = False
        try:
            return fn(self, *a)
        finally:
            self.native_projection = True

    def both(self, xy_pred):
        hold = self._held_cusp
        out = refs(self, xy_pred)
        crossed, self._held_cusp = self._held_cusp, hold
        np.testing.assert_array_equal(out, python(self, refs, xy_pred))
        assert self._held_cusp == crossed
        compared[0] += 1
        crossing.append(crossed is not None)
        held.append(hold is not None)
        return out

    def both_vessel(self, p, j0, tol=None):
        out = vessel(self, p, j0, tol)
        assert python(self, vessel, p, j0, tol) == out
        return out

    monkeypatch.setattr(T.PlanGuidance, "_stage_refs", both)
    monkeypatch.setattr(T.PlanGuidance, "_project_vessel", both_vessel)
    s = load_mpc_settings(params=params).replace(cost_gap_every=0)
    assert run_mission(params, load_course(name), s).summary()["finished"]
    assert compared[0] > 50
    if name in ("tank_uturn", "inside"):   # plans with cusps: stages come to one, and it is held
        assert sum(crossing) > 5 and sum(held) > 5


def _predicted_pass(offset_m, at_stage, n=25, wp=(3.0, 0.0), x0=1.0):
    """Predicted positions north along y = offset_m from x0 to past ``wp``, closest to it at stage ``at_stage``."""
    step = (wp[0] - x0) / at_stage
    return np.column_stack([x0 + step * np.arange(n), np.r_[0.0, np.full(n - 1, offset_m)]])


@pytest.mark.parametrize("offset_m, at_stage, stages, aborts", [
    (0.35, 4, 10, True),     # passes outside the 0.3 m circle, 4 stages ahead: aborted
    (0.20, 4, 10, False),    # passes inside it
    (0.35, 15, 10, False),   # outside, but further ahead than abort_stages
    (1.00, 4, 10, False),    # further off than replan_distance_m past the circle: no near miss
    (0.35, 4, 0, False),     # outside, the abort off
])
def test_an_approach_the_prediction_misses_is_aborted_and_replanned(offset_m, at_stage, stages, aborts):
    # By hand: a straight plan north to a waypoint at 3 m; the prediction's closest approach is
    # `offset_m` to the side, `at_stage` stages ahead. With abort_stages, once the last plan is
    # abort_settle_s old, abort_samples samples in a row of a pass outside the counted circle, by
    # no more than replan_distance_m (0.6 m), replan from the pose (counted as aborted, not
    # missed); a pass inside it, or further off, or further ahead than abort_stages, or with the
    # abort off, keeps the plan.
    g = _guidance([[3.0, 0.0], [6.0, 0.0]], radius=0.3, abort_stages=stages, abort_samples=2, abort_settle_s=3.0)
    xy = _predicted_pass(offset_m, at_stage)
    for t in (0.0, 0.4, 0.8):   # within the settle time after the start plan: never
        g.stage_params(xy, xy[0], 0.0, t_s=t)
    assert len(g.events) == 1
    g.stage_params(xy, xy[0], 0.0, t_s=3.2)
    assert len(g.events) == 1   # one sample is not yet a row of abort_samples
    g.stage_params(xy, xy[0], 0.0, t_s=3.6)
    assert (len(g.events) == 2) == aborts
    assert g.aborted_approaches == int(aborts) and g.missed_approaches == 0
    if aborts:
        assert g.events[1].reason.startswith("the prediction passes waypoint 0 0.35 m off")
        assert g.events[1].from_waypoint == 0   # the replan still goes to the waypoint it aborted


def test_the_abort_counts_the_estimate_s_margin():
    # The counted circle is the acceptance radius less the estimate's margin (as the progress
    # counts it): a pass 0.25 m off a 0.3 m circle aborts with a 0.1 m margin, not without.
    for margin, aborts in ((0.0, False), (0.1, True)):
        g = _guidance([[3.0, 0.0], [6.0, 0.0]], radius=0.3, abort_stages=10, abort_samples=1, abort_settle_s=0.0)
        g.progress.margin_m = margin
        xy = _predicted_pass(0.25, 4)
        g.stage_params(xy, xy[0], 0.0, t_s=0.0)
        g.stage_params(xy, xy[0], 0.0, t_s=0.4)
        assert g.aborted_approaches == int(aborts)


def test_the_plan_passes_off_centre_within_its_share_of_the_counted_circle(params):
    from kbctrl.plan.planner import plan_course
    s = load_mpc_settings(params=params).replace(plan_pass_within=0.5, cost_gap_every=0)
    course = load_course("inside")
    mpc = PathMPC(params, s, course)
    assert run_mission(params, course, s, mpc=mpc).summary()["finished"]
    g = mpc.guidance
    first = g.plans[0]
    share = 0.5 * np.array([g.progress.counted_radius(i) for i in range(course.n)])
    share[-1] = 0.0                                    # the last waypoint through its centre
    np.testing.assert_allclose(first.pass_within_m, share)
    assert np.all(np.abs(first.pass_offsets_m) <= share + 1e-12)
    # the same search through the centres is among its candidates: its objective is never better
    centre = plan_course(first.start, course.waypoints_m, first.limits, headings=s.plan_headings,
                         reverse=first.reverse, cusp_s=first.cusp_s)
    assert first.cost_s <= centre.cost_s + 1e-9
    # each waypoint's place on the sampled path is its pass point
    sm = first.ground_samples(s.plan_sample_m)
    j = np.minimum(np.searchsorted(sm.s_m, first.waypoint_s_m - 1e-9), len(sm.s_m) - 1)
    assert np.max(np.hypot(sm.x_m[j] - first.pass_points_m[:, 0], sm.y_m[j] - first.pass_points_m[:, 1])) < 1e-6
    # steering on an estimate, three of its margins come off: 0.5 x (0.25 - 0.02) - 3 x 0.02 = 0.055 m
    g.progress.margin_m = 0.02
    g.progress.active = 0
    g.replan(0.0, np.r_[course.start_xy_m, course.start_psi_rad], "test")
    np.testing.assert_allclose(g.plan.pass_within_m, [0.055, 0.055, 0.0])
    g.progress.margin_m = 0.05                           # 0.5 x 0.2 - 0.15 < 0: through the centres
    g.replan(0.0, np.r_[course.start_xy_m, course.start_psi_rad], "test")
    assert g.plan.pass_offsets_m is None
    for bad in (1.0, -0.2):
        with pytest.raises(ConfigError, match="plan_pass_within"):
            load_mpc_settings(params=params, overrides={"plan_pass_within": bad})
