"""Guidance on a planned path: the MPC tracks the planner's curve, forwards and backwards.

The planner (:mod:`kbctrl.plan`) gives a feasible path through the waypoints:
Dubins or Reeds-Shepp arcs at the vessel's turning radius, with cusps where the
wave reverses. This module turns it into the MPC's stage references, in the
same parameter layout as the waypoint LOS of :mod:`kbctrl.mpc.guidance`:

* progress: every predicted position is projected onto the sampled path, the
  projection moving only forwards along it and never across a cusp until the
  prediction has come within ``cusp_tolerance_m`` of the cusp (or passed it), so
  that a stage is on the leg it will really sail;
* reference: line of sight on the path's tangent at the projection, with the
  lookahead ``plan_lookahead_m`` (a stage parameter of the OCP; about twice the
  turning radius, as the yaw rate takes ~10 s to build up), the cross-track error measured from that tangent
  (the distance to the path to second order), and the direction of the leg:
  reversing, the vessel points against its course and the speed reference is
  the plan's reverse speed;
* before a cusp the speed reference tapers linearly over the last
  ``cusp_brake_m``, so the plan stops at the cusp instead of sailing past it;
* replanning: when the vessel is more than ``replan_distance_m`` off the path,
  or has passed the active waypoint's place on the path without reaching it
  (a missed acceptance circle: the plan then re-approaches it with a planned
  manoeuvre), the planner is called again from the present pose through the
  remaining waypoints.

Line of sight on the planned curve was chosen over a contouring formulation
with a progress state: it leaves the OCP (and its compiled QP) unchanged, keeps
every stage's cost a function of that stage alone, and its one length scale
(the lookahead) was enough to track arcs of the minimum radius (measured in
benchmarks/bench_mpc.py); the horizon's projections make it see the curve ahead.
"""
from __future__ import annotations

import bisect
import ctypes
import functools
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kbctrl.model.geometry import ssa
from kbctrl.mpc import guidance as G
from kbctrl.mpc.course import Course
from kbctrl.mpc.progress import FollowsProgress, WaypointProgress
from kbctrl.plan.path import PathSamples
from kbctrl.plan.planner import CoursePlan, plan_course_in_current
from kbctrl.plan.turning import TurnLimits

WAYPOINT_CUSP_TOL_M = 0.02
"""How far short of a cusp on an unreached waypoint a position counts as at the cusp (m)."""
PASS_MARGINS = 3.0
"""Steering on an estimate, a plan passing off centre (``pass_within``) gives up this many of the
progress margin (``waypoint_margin_sigma`` standard deviations of the position estimate) from its
offset: the noisy tank campaign missed approaches with the whole offset (see mpc.yaml)."""


class _PathStruct(ctypes.Structure):
    """``kb_path`` of ``projection.c``: a plan's samples as the C projection reads them."""

    _fields_ = [("xyt", ctypes.c_void_p), ("s", ctypes.c_void_p), ("leg", ctypes.c_void_p),
                ("leg_end", ctypes.c_void_p), ("cusp_end", ctypes.c_void_p), ("cusp_wp", ctypes.c_void_p),
                ("span", ctypes.c_longlong), ("sample_m", ctypes.c_double), ("cusp_tol", ctypes.c_double),
                ("wp_cusp_tol", ctypes.c_double)]


@functools.lru_cache(maxsize=1)
def _projection_library():
    """The projection compiled from ``projection.c`` (once, into the cache), or None: no C compiler,
    or ``KBCTRL_NO_COMPILE`` set (the Python projection then, the same numbers)."""
    if os.environ.get("KBCTRL_NO_COMPILE"):
        return None
    from kbctrl.model.codegen import shared_library
    path = shared_library("kb_projection", (Path(__file__).parent / "projection.c").read_bytes(),
                          ["-ffp-contract=off"])
    if path is None:
        return None
    lib = ctypes.CDLL(str(path))
    vp, ll, dbl = ctypes.c_void_p, ctypes.c_longlong, ctypes.c_double
    lib.kb_project.restype = None
    lib.kb_project.argtypes = [vp, dbl, dbl, ll, dbl, ll, vp]
    lib.kb_stage_refs.restype = None
    lib.kb_stage_refs.argtypes = [vp, vp, ll, ll, ll, ll, ll, vp, vp, vp, vp, vp, ll]
    return lib


class _NativePath:
    """The C projection and stage table on one plan's samples (``PlanGuidance._native_path``); it
    keeps alive the arrays the C reads."""

    COLS = np.array([G.P0X, G.WX, G.WY, G.DIR, G.U_SCALE, G.W_CTE, G.LOOK], dtype=np.int64)
    """The stage table's columns ``kb_stage_refs`` writes (its ``C_*``)."""

    def __init__(self, lib, g: PlanGuidance):
        st = g.settings
        assert G.TX == G.P0X + 2 and G.TY == G.P0X + 3 and G.P0Y == G.P0X + 1   # the four from P0X on
        self.cusp_wp = g._cusp_wp
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (g._xy_t, g.samples.s_m, g._per_sample)] + [
            np.ascontiguousarray(a, dtype=np.int64) for a in (g.samples.leg, g._leg_end, g._is_cusp_end, g._cusp_wp)]
        self._arrays = arrays
        xyt, s, per_sample, leg, leg_end, cusp_end, cusp_wp = (a.ctypes.data for a in arrays)
        self._struct = _PathStruct(xyt, s, leg, leg_end, cusp_end, cusp_wp, g._span, st.sample_m,
                                   st.cusp_tolerance_m, WAYPOINT_CUSP_TOL_M)
        self._p = ctypes.addressof(self._struct)
        self._one, self._refs = lib.kb_project, lib.kb_stage_refs
        self._out = np.zeros(2, dtype=np.int64)
        self.vals = np.array([0.0, 0.0, math.nan, st.waypoint_focus_m, st.waypoint_focus, st.waypoint_lookahead_m,
                              -1.0])
        """``kb_stage_refs``' values (its ``V_*``): the waypoint (x, y), its arc length on the path (NaN:
        none), waypoint_focus_m, waypoint_focus, waypoint_lookahead_m (the settings', fixed here) and
        the approach zone (< 0: none); :meth:`PlanGuidance._stage_refs` sets the others each call."""
        self._fixed = (per_sample, self.COLS.ctypes.data, self.vals.ctypes.data)
        self._out_p = self._out.ctypes.data

    def one(self, p: np.ndarray, j0: int, tol: float, active: int) -> tuple[int, bool]:
        """:meth:`PlanGuidance._project` of one point, with its tolerance given."""
        self._one(self._p, float(p[0]), float(p[1]), j0, tol, active, self._out_p)
        return int(self._out[0]), bool(self._out[1])

    def refs(self, xy: np.ndarray, j: int, active: int, hold: tuple[int, int] | None,
             out: np.ndarray) -> tuple[int, int] | None:
        """The stages' projections from the vessel's sample ``j`` into ``out`` (the template's copy,
        row-major, with :attr:`vals` set) as :meth:`PlanGuidance._stage_refs` makes them in Python;
        returns the cusp crossed (its sample and the first stage after it) or None."""
        xy = np.ascontiguousarray(xy, dtype=float)
        hj, hk = hold if hold is not None else (-1, -1)
        self._refs(self._p, xy.ctypes.data, len(xy), j, active, hj, hk, self._out_p, *self._fixed,
                   out.ctypes.data, out.shape[1])
        c = self._out
        return (int(c[0]), int(c[1])) if c[0] >= 0 else None


@dataclass(frozen=True)
class TrackingSettings:
    """How the MPC follows a plan (the ``plan_*`` keys of mpc.yaml)."""

    lookahead_m: float = 2.5
    sample_m: float = 0.05
    cusp_tolerance_m: float = 0.2
    cusp_brake_m: float = 0.0
    replan_distance_m: float = 0.6
    headings: int = 36
    reverse: bool = True
    cusp_s: float = 0.0
    """Time charged per cusp in the planner's objective (s): stopping and reaching reverse speed costs ~3 s."""
    pass_straight_m: float = 0.0
    """Each waypoint is passed on a straight this long, centred on it (:func:`kbctrl.plan.plan_course`)."""
    pass_within: float = 0.0
    """The plan may pass each waypoint this fraction of its counted circle's radius off its centre
    (``pass_within_m`` of :func:`kbctrl.plan.plan_course`; 0: through the centres)."""
    cross_track_scale: float = 2.0
    """Factor on the cross-track residual (its weight goes with the square) on the planned path."""
    waypoint_focus: float = 2.0
    """Factor on the cross-track residual within ``waypoint_focus_m`` of the active waypoint along the path."""
    waypoint_focus_m: float = 0.6
    waypoint_lookahead_m: float = 0.0
    approach_speed_m_s: float = 0.0
    """Forward speed reference near the active waypoint (m/s; 0: the plan's own throughout): along the
    path within its acceptance radius + 0.35 m of it, and at least ``waypoint_focus_m``."""
    current_change_m_s: float = 0.02
    """Replan when the current's estimate has moved this far from the plan's (m/s)."""
    current_replan_s: float = 10.0
    """... but not sooner than this after the last plan (s): an estimate converging moves every sample."""
    cusp_replan_deg: float = 0.0
    """Replan on reaching a cusp when the vessel's heading is off the plan's there by more than this
    (deg; 0: never): stopped at the cusp, it starts the next leg from its own pose."""
    start_motion: bool = False
    """A replan weighs the vessel's motion: a plan that sets off against it starts with a cusp, charged
    ``cusp_s`` times the vessel's speed through the water as a fraction of the plan's speed that way
    (``start_direction`` of :func:`kbctrl.plan.plan_course`; :attr:`PlanGuidance.surge_m_s`). False:
    every plan is made as from rest."""
    cusp_hold: bool = True
    """Hold a cusp the stages came to: the stage that first followed the next leg in the last
    sample's references (one stage earlier now, the plan having moved a sample on) follows it again,
    and so do the stages after it, while its prediction is within twice the cusp's tolerance short
    of the cusp (``cusp_tolerance_m``; at a cusp on a waypoint not reached yet, ``WAYPOINT_CUSP_TOL_M``),
    as the vessel itself counts as at an ordinary cusp when stopped within twice its tolerance. Without it, a plan
    that brakes for the cusp stops its prediction short of it, the next references no longer turn
    there, the next plan sails on past it, and the references turn again: the plans alternate from
    sample to sample, and the first input, between the two, crawls."""
    stall_s: float = 15.0
    """Replan when the vessel has not moved along the path for this long (s)."""
    lag_s: float = 8.0
    """The window of the progress-rate check (s): see ``lag_fraction``."""
    lag_fraction: float = 0.0
    """Replan when, over the last ``lag_s``, the vessel moved along the path less than this fraction
    of what the plan's speed there would have carried it (0: off). A vessel hovering off its
    backing leg creeps along it and never trips the stall rule."""
    forward_after: int = 3
    """After this many replans for being stuck (stall or lag) towards one waypoint, plan forwards only,
    for the rest of the course: backing the vessel failed to sail, in these conditions, is not offered
    again (0: never)."""
    forward_only_ratio: float = 3.0
    """... unless the forwards-only plan takes over this many times as long as the plan that may back
    (0: always forwards only): waypoints inside the turning circle cost loops of several circles
    forwards, which no failed backing makes up for."""
    window_m: float = 3.0
    """How far ahead of the last projection a position may project (m): more than a stage's travel."""
    abort_stages: int = 0
    """Abort an approach the prediction misses (0: never): when the MPC's predicted path comes closest
    to the active waypoint within this many stages ahead (not now) outside the circle the
    controller counts (the acceptance radius less the estimate's margin) but within
    ``replan_distance_m`` of the circle's edge (a near miss; further off, the vessel is not yet on
    its plan, as when it starts from rest), on ``abort_samples`` samples in a row and at least
    ``abort_settle_s`` after the last plan, replan from the pose: the planner's manoeuvre to the
    waypoint (backing where that is faster) instead of a pass outside it, followed by a
    re-approach found after the miss. Counted in ``aborted_approaches``."""
    abort_samples: int = 2
    """Samples in a row the prediction must miss before an approach is aborted (``abort_stages``)."""
    abort_settle_s: float = 3.0
    """No abort within this long after the last plan (s): the MPC's prediction takes that to follow a new plan."""


@dataclass
class PlanEvent:
    """One (re)plan: when, why, from which waypoint, and what it cost and promised."""

    t_s: float
    reason: str
    from_waypoint: int
    plan_s: float
    planned_time_s: float
    reverse_length_m: float


@dataclass
class PlanGuidance(FollowsProgress):
    """Stage references from a planned path, with the course's waypoint progress and replanning.

    Parameters
    ----------
    course : Course
    base_limits : TurnLimits
        The planner's radii and speeds in still water, with the MPC's margin.
    u_ref_m_s : float
        The MPC's cruise speed: the stage speed references are multiples of it.
    settings : TrackingSettings
    rule : {"circle", "gate"}
        The waypoint rule; under the gate rule each gate faces the plan's course there.
    """

    course: Course
    base_limits: TurnLimits
    """The planner's radii and speeds through the water."""
    u_ref_m_s: float
    settings: TrackingSettings = field(default_factory=TrackingSettings)
    rule: str = "circle"
    progress: WaypointProgress = field(init=False)
    plan: CoursePlan | None = field(init=False, default=None)
    events: list[PlanEvent] = field(init=False, default_factory=list)
    missed_approaches: int = field(init=False, default=0)
    aborted_approaches: int = field(init=False, default=0)
    """Approaches abandoned before the waypoint because the prediction missed it (``abort_stages``)."""
    kept_plans: int = field(init=False, default=0)
    """Replans for a waypoint reached early that were no faster than the rest of the plan, and not taken."""
    plans: list[CoursePlan] = field(init=False, default_factory=list)
    current_ne: tuple[float, float] = (0.0, 0.0)
    """The current (north, east, m/s) the next plan is made for: an estimator's estimate, or none."""
    surge_m_s: float = 0.0
    """The vessel's surge speed through the water (m/s), which the controller sets before each
    :meth:`stage_params` where ``TrackingSettings.start_motion`` asks for it: under way, a replan's
    first cusp is charged."""
    planning_s: float = field(init=False, default=0.0)
    """Wall time spent planning so far (s), every plan's, the kept ones' too: the controller takes
    it out of its step times."""
    native_projection: bool = True
    """Project on the plan in C (``projection.c``, compiled once) where a C compiler built it; off,
    or without one, the same projection in Python (:meth:`_project`, the reference of the tests)."""

    def __post_init__(self) -> None:
        self.progress = WaypointProgress(self.course.waypoints_m, self.course.radii_m, self.rule,
                                         start_m=np.asarray(self.course.start_xy_m))
        self._first_wp = 0
        self._j = 0
        self._last_xy: tuple[float, float] | None = None
        self._last_t = 0.0
        self._template: np.ndarray | None = None   # the stage parameters that no plan changes
        self._held_cusp: tuple[int, int] | None = None
        """The cusp the last references turned at (its sample) and the first stage after it (cusp_hold)."""
        self._progress_t: float | None = None
        self._stuck = (0, 0)
        """(waypoint, replans for being stuck on the way to it)."""
        self._forwards_only = False
        self._abort_count = 0
        self._kept_for: int | None = None
        """The waypoint reached early whose replan was no faster than the plan, which was kept."""
        self.limits = self.base_limits
        self._span = int(math.ceil(self.settings.window_m / self.settings.sample_m))
        """Samples in the projection's window."""
        self._native: _NativePath | None = None

    @property
    def planned_time_s(self) -> float | None:
        """The first plan's time for the whole course (s)."""
        return self.events[0].planned_time_s if self.events else None

    # ---- planning
    def _start_direction(self) -> float:
        """The vessel's motion for the planner (1 forwards at the plan's speed, -1 backing at its
        backing speed, 0 at rest; clipped), from :attr:`surge_m_s`."""
        u = float(self.surge_m_s)
        if not self.settings.start_motion or not math.isfinite(u):
            return 0.0
        lim = self.limits
        v = lim.v_forward_m_s if u >= 0.0 else lim.v_reverse_m_s
        return 0.0 if v <= 0.0 else max(-1.0, min(1.0, u / v))

    def _rest_cost_s(self, j: int) -> float:
        """The present plan's objective from its sample ``j`` on (s): its time from there, and
        ``cusp_s`` for each cusp still ahead."""
        assert self.plan is not None
        ahead = len(self._cusp_js) - bisect.bisect_right(self._cusp_js, j)
        return float(self.plan.time_s - self.samples.t_s[j]) + self.settings.cusp_s * ahead

    def replan(self, t_s: float, pose: np.ndarray, reason: str, keep_from: int | None = None) -> None:
        """Plan from ``pose`` (x, y, psi) through the waypoints not yet reached.

        ``keep_from``: the vessel's sample on the present plan, which stays where the new plan's
        objective is no better than the rest of it (:attr:`kept_plans` counts those; no event)."""
        rest_s = self._rest_cost_s(keep_from) if keep_from is not None and self.plan is not None else None
        i = min(self.active, self.course.n - 1)
        t0 = time.perf_counter()
        c = np.asarray(self.current_ne, dtype=float)
        if self._stuck[0] != i:
            self._stuck = (i, 0)
        if reason.startswith(("no progress", "behind the plan")):
            self._stuck = (i, self._stuck[1] + 1)
        after = self.settings.forward_after
        if after and self._stuck[1] >= after:
            # The vessel has not followed its plans' backing here: forwards only, for the rest of the course.
            self._forwards_only = True
        reverse = self.settings.reverse and not self._forwards_only

        def plan(reverse: bool) -> CoursePlan:
            return plan_course_in_current(pose, self.course.waypoints_m[i:], self.limits, c,
                                          headings=self.settings.headings, reverse=reverse,
                                          pass_straight_m=self.settings.pass_straight_m, cusp_s=self.settings.cusp_s,
                                          pass_within_m=within, start_direction=self._start_direction())
        within = self._pass_within(i)
        new = plan(reverse)
        ratio = self.settings.forward_only_ratio
        if self.settings.reverse and not reverse and ratio > 0.0:
            backing = plan(True)
            if new.time_s > ratio * backing.time_s:
                new = backing
        if rest_s is not None and new.cost_s >= rest_s:
            self._kept_for = self.active - 1
            self.kept_plans += 1
            self.planning_s += time.perf_counter() - t0
            return
        self._kept_for = None
        self.plan = new
        self.plans.append(self.plan)
        self._held_cusp = None
        self._take_samples(self.plan.ground_samples(self.settings.sample_m))
        sm = self.samples
        self._first_wp = i
        self._j = 0
        self._progress_t = t_s
        self._history: deque[tuple[float, float, int]] = deque()
        # Each remaining waypoint's place on the path, and under the gate rule its gate's facing.
        self._wp_j = np.searchsorted(sm.s_m, self.plan.waypoint_s_m - 1e-9)
        self._wp_j = np.minimum(self._wp_j, len(sm.s_m) - 1)
        for k, j in enumerate(self._wp_j):
            self.progress.set_gate_direction(i + k, float(sm.course_rad[j]))
        # A cusp within a waypoint's acceptance radius of it (along the path): the vessel turns its
        # wave there only once it has the waypoint, not cusp_tolerance_m short of it.
        self._cusp_wp = np.full(len(self._leg_end), -1)
        for g in np.flatnonzero(self._is_cusp_end):
            near = np.abs(self.plan.waypoint_s_m - sm.s_m[self._leg_end[g]]) <= self.course.radii_m[i:]
            if np.any(near):
                self._cusp_wp[g] = i + int(np.argmax(near))
        plan_s = time.perf_counter() - t0
        self.planning_s += plan_s
        self.events.append(PlanEvent(t_s, reason, i, plan_s, self.plan.time_s, self.plan.reverse_length_m))

    def _pass_within(self, i: int) -> np.ndarray:
        """How far off centre a plan from waypoint ``i`` on may pass each waypoint (m): ``pass_within``
        of the circle it counts in now, less PASS_MARGINS of the progress margin (steering on an
        estimate, whose error the circle must still hold); the last waypoint through its centre."""
        pr = self.progress
        within = np.array([max(0.0, self.settings.pass_within * pr.counted_radius(k) - PASS_MARGINS * pr.margin_m)
                           for k in range(i, self.course.n)])
        within[-1] = 0.0
        return within

    def _take_samples(self, sm: PathSamples) -> None:
        """Follow the sampled path ``sm``: its points and tangents, and where its legs end."""
        self.samples: PathSamples = sm
        self._native = None   # built for these samples at its first use (_native_path)
        # One table of point and tangent per sample (the stage parameters P0X..TY); _xy and _t are views.
        self._xy_t = np.column_stack([sm.x_m, sm.y_m, np.cos(sm.course_rad), np.sin(sm.course_rad)])
        self._xy, self._t = self._xy_t[:, :2], self._xy_t[:, 2:]
        legs = sm.leg
        self._leg_end = np.array([np.flatnonzero(legs == g)[-1] for g in range(int(legs[-1]) + 1)])
        self._is_cusp_end = np.arange(len(self._leg_end)) < len(self._leg_end) - 1
        self._cusp_js = self._leg_end[self._is_cusp_end].tolist()
        # Per sample, the rest of what a stage's parameters take from it: the direction, the arc
        # length, and the plan's own speed as a multiple of the OCP's u_ref (signed), cruising and
        # at the approach speed, tapered over cusp_brake_m before a cusp so the plan stops there.
        st, lim = self.settings, self.limits
        d = sm.direction.astype(float)
        taper = np.ones(len(d))
        if st.cusp_brake_m > 0:
            to_end = sm.s_m[self._leg_end[legs]] - sm.s_m
            taper = np.where(self._is_cusp_end[legs], np.clip(to_end / st.cusp_brake_m, 0.5, 1.0), 1.0)
        approach = st.approach_speed_m_s if st.approach_speed_m_s > 0.0 else lim.v_forward_m_s
        self._per_sample = np.column_stack(
            [d, sm.s_m] + [d * (np.where(d > 0, v, lim.v_reverse_m_s) / self.u_ref_m_s * taper)
                           for v in (lim.v_forward_m_s, approach)])

    def _native_path(self) -> _NativePath | None:
        """The C projection on the present plan's samples (built at its first use), or None:
        ``native_projection`` off, or no compiled projection."""
        if not self.native_projection:
            return None
        nat = self._native
        if nat is None or nat.cusp_wp is not self._cusp_wp:
            lib = _projection_library()
            if lib is None:
                return None
            nat = self._native = _NativePath(lib, self)
        return nat

    def _project_vessel(self, p: np.ndarray, j0: int, tol: float | None = None) -> tuple[int, bool]:
        """:meth:`_project`, in C where it is built."""
        native = self._native_path()
        if native is None:
            return self._project(p, j0, tol)
        return native.one(p, j0, self.settings.cusp_tolerance_m if tol is None else tol, self.active)

    def _project(self, p: np.ndarray, j0: int, tol: float | None = None) -> tuple[int, bool]:
        """Nearest sample to p from j0 on, within its leg and the window; and whether p has come to the leg's end.

        p has come to a cusp when it is less than ``tol`` (default ``cusp_tolerance_m``) short of it
        along the arriving leg, or past it. At a cusp on a waypoint not reached yet, only within
        ``WAYPOINT_CUSP_TOL_M`` of it, the vessel's own position and the predicted stages alike:
        the stages turn onto the next leg only where the prediction comes to the cusp itself or
        passes it, so the plan sails to the waypoint and brakes there, and the vessel's
        reference stays on the arriving leg until it has the waypoint. (With the stages turning
        at ``cusp_tolerance_m``, 0.2 m, the plan braked 0.2 m short, and a vessel steering on an
        estimate counted the waypoint at the edge of its circle, where the true position was
        outside it in 3 of 50 tank slaloms.)

        This is the projection's reference in Python; :meth:`_project_vessel` and
        :meth:`_stage_refs` call its C (``projection.c``) where it is built.
        """
        leg = int(self.samples.leg[j0])
        j_end = int(self._leg_end[leg])
        j1 = min(j_end, j0 + self._span)
        d = self._xy[j0:j1 + 1] - p
        d *= d
        j = j0 + int((d[:, 0] + d[:, 1]).argmin())
        at_end = False
        tol = self._cusp_tolerance(leg, tol)
        if self._is_cusp_end[leg] and self.samples.s_m[j_end] - self.samples.s_m[j] <= tol + self.settings.sample_m:
            along = float((self._xy[j_end] - p) @ self._t[j_end])   # > 0: short of the cusp
            if along < tol:
                j, at_end = j_end, True
        return j, at_end

    def _cusp_tolerance(self, leg: int, tol: float | None = None) -> float:
        """How far short of the cusp ending ``leg`` a position counts as there: ``tol`` (default
        ``cusp_tolerance_m``), at most ``WAYPOINT_CUSP_TOL_M`` at a cusp on a waypoint not reached yet."""
        tol = self.settings.cusp_tolerance_m if tol is None else tol
        if self._is_cusp_end[leg] and self._cusp_wp[leg] >= self.active:
            tol = min(tol, WAYPOINT_CUSP_TOL_M)
        return tol

    def _held(self, p: np.ndarray, j: int, cusp_j: int) -> tuple[int, bool]:
        """Whether a stage at ``p`` (projected on sample ``j``) is at the held cusp ``cusp_j``: on the leg
        that ends there and within twice the cusp's tolerance short of it (see ``cusp_hold``)."""
        leg = int(self.samples.leg[j])
        if int(self._leg_end[leg]) != cusp_j:
            return j, False
        tol = self._cusp_tolerance(leg)
        along = float((self._xy[cusp_j] - p) @ self._t[cusp_j])   # > 0: short of the cusp
        return (cusp_j, True) if along < 2.0 * tol else (j, False)

    def _step_vessel(self, t_s: float, xy0: np.ndarray, psi0: float) -> None:
        """Move the vessel's projection; replan when it is off the path or has missed its waypoint."""
        x0, y0 = xy0.tolist()
        if self.plan is None:
            self.replan(t_s, np.r_[xy0, psi0], "start")
        elif (math.hypot(self.current_ne[0] - self.plan.current_ne[0], self.current_ne[1] - self.plan.current_ne[1])
              > self.settings.current_change_m_s
              and t_s - self.events[-1].t_s >= self.settings.current_replan_s):
            self.replan(t_s, np.r_[xy0, psi0], "the current's estimate changed")
        j, at_end = self._project_vessel(xy0, self._j)
        if not at_end and self._last_xy is not None:
            # Stopped (or backing off) short of a cusp, within twice the tolerance: it is there. A
            # vessel stopped where a short leg begins (two cusps closer than four tolerances) has not
            # come to its end, though: it is there once it has come half the leg's way, or, on a
            # plan's first leg (from the pose of a vessel under way), once it moves the next leg's
            # way at a quarter of this leg's speed or more (the plan set off against its motion).
            leg = int(self.samples.leg[j])
            end = int(self._leg_end[leg])
            tx, ty = self._t[end].tolist()
            moved = (x0 - self._last_xy[0]) * tx + (y0 - self._last_xy[1]) * ty
            if moved <= 0.0 and self._at_leg_end_if_stopped(j, leg, end, moved, t_s - self._last_t):
                j, at_end = self._project_vessel(xy0, j, tol=2.0 * self.settings.cusp_tolerance_m)
        self._last_xy = (x0, y0)
        self._last_t = t_s
        if at_end:
            j += 1   # over the cusp: the next leg starts with the same point, the other way
            tol = self.settings.cusp_replan_deg
            if tol > 0 and not self.progress.finished:
                off_deg = abs(math.degrees(ssa(psi0 - float(self.samples.heading_rad[j]))))
                if off_deg > tol:
                    self.replan(t_s, np.r_[xy0, psi0], f"at a cusp {off_deg:.0f} deg off the plan's heading")
                    return
        if j > self._j or self._progress_t is None:
            self._progress_t = t_s
        self._j = j
        if self.progress.finished:
            return   # the course is done: nothing to replan for (the mission ends at this sample)
        if t_s - self._progress_t > self.settings.stall_s:
            self.replan(t_s, np.r_[xy0, psi0], f"no progress along the path for {self.settings.stall_s:g} s")
            return
        if self._lagging(t_s, j):
            self.replan(t_s, np.r_[xy0, psi0], f"behind the plan: under {self.settings.lag_fraction:.0%} of its "
                                               f"speed for {self.settings.lag_s:g} s")
            return
        px, py = self._xy[j].tolist()
        off = math.hypot(px - x0, py - y0)
        if off > self.settings.replan_distance_m:
            self.replan(t_s, np.r_[xy0, psi0], f"off the path by {off:.2f} m")
            return
        k = self.active - self._first_wp
        if 0 <= k < len(self._wp_j) and j > self._wp_j[k]:
            s_past = float(self.samples.s_m[j] - self.samples.s_m[self._wp_j[k]])
            if s_past > self.course.radii_m[self.active] + self.settings.replan_distance_m:
                self.missed_approaches += 1
                self.replan(t_s, np.r_[xy0, psi0], f"missed waypoint {self.active}")
                return
        if 0 < k <= len(self._wp_j) and self._kept_for != self.active - 1:
            s_short = float(self.samples.s_m[self._wp_j[k - 1]] - self.samples.s_m[j])
            if s_short > self.course.radii_m[self.active - 1] + self.settings.replan_distance_m:
                # A waypoint reached well before the path got there (a short cut): plan on from here,
                # unless that is no faster than the rest of the plan (the vessel is on it).
                self.replan(t_s, np.r_[xy0, psi0], f"waypoint {self.active - 1} reached early", keep_from=j)

    def _at_leg_end_if_stopped(self, j: int, leg: int, end: int, moved: float, dt_s: float) -> bool:
        """Whether a vessel at sample ``j`` of ``leg`` (its last sample ``end``), not moving on towards
        the leg's end (``moved`` m along it over the last ``dt_s``), may count as at that end within
        twice the cusp tolerance: once it has come half the leg's way, or on a plan's first leg once it
        moves the next leg's way at a quarter of this leg's speed or more."""
        s_m = self.samples.s_m
        first = int(self._leg_end[leg - 1]) + 1 if leg > 0 else 0
        if 2.0 * s_m[j] >= s_m[first] + s_m[end]:
            return True
        lim = self.limits
        v_leg = lim.v_forward_m_s if self.samples.direction[end] > 0 else lim.v_reverse_m_s
        return leg == 0 and moved < 0.0 and -moved >= 0.25 * v_leg * dt_s

    def _lagging(self, t_s: float, j: int) -> bool:
        """Whether the progress over the last ``lag_s`` fell below ``lag_fraction`` of the plan's speed.

        A window in which the vessel crossed a cusp does not count: stopping and reversing
        the wave takes the time the plan does not give it.
        """
        st = self.settings
        if st.lag_fraction <= 0.0:
            return False
        s_j = float(self.samples.s_m[j])
        h = self._history
        h.append((t_s, s_j, j))
        while len(h) > 1 and h[1][0] <= t_s - st.lag_s:
            h.popleft()
        t0, s0, j0 = h[0]
        if t_s - t0 < st.lag_s - 1e-9:
            return False
        cusps = self._cusp_js
        i = bisect.bisect_left(cusps, j0)
        if i < len(cusps) and cusps[i] < j:   # a cusp in [j0, j)
            return False
        v = self.limits.v_forward_m_s if self.samples.direction[j] > 0 else self.limits.v_reverse_m_s
        return s_j - s0 < st.lag_fraction * v * (t_s - t0)

    def stage_params(self, xy_pred: np.ndarray, xy0: np.ndarray, psi0: float,
                     psi_pred: np.ndarray | None = None, t_s: float = 0.0) -> np.ndarray:
        """Parameters of each stage (len(xy_pred), 14) from the predicted positions of the previous plan."""
        n_events = len(self.events)
        xy0, xy_pred = np.asarray(xy0, dtype=float), np.asarray(xy_pred, dtype=float)
        self._step_vessel(t_s, xy0, float(psi0))
        if self.settings.abort_stages > 0 and len(self.events) == n_events:
            self._abort_if_missed(t_s, xy_pred, xy0, float(psi0))
        return self._stage_refs(xy_pred)

    def _abort_if_missed(self, t_s: float, xy_pred: np.ndarray, xy0: np.ndarray, psi0: float) -> None:
        """Replan when the prediction passes the active waypoint outside its counted circle (``abort_stages``)."""
        st, i = self.settings, self.active
        if self.progress.finished or i >= self.course.n or t_s - self.events[-1].t_s < st.abort_settle_s:
            self._abort_count = 0
            return
        wx, wy = self.course.waypoints_m[i]
        d = np.hypot(xy_pred[:, 0] - wx, xy_pred[:, 1] - wy)
        k = int(d.argmin())
        radius = float(self.course.radii_m[i])
        counted = self.progress.counted_radius(i)
        if 0 < k <= st.abort_stages and k < len(d) - 1 and counted < d[k] <= radius + st.replan_distance_m:
            self._abort_count += 1
            if self._abort_count >= st.abort_samples:
                self._abort_count = 0
                self.aborted_approaches += 1
                self.replan(t_s, np.r_[xy0, psi0], f"the prediction passes waypoint {i} {d[k]:.2f} m off "
                                                   f"(the counted circle {counted:.2f} m)")
        else:
            self._abort_count = 0

    def _stage_refs(self, xy_pred: np.ndarray) -> np.ndarray:
        """The stage parameters from the vessel's projection on: the projections and references alone
        (no state changes). In C where it is built (``projection.c``), else in Python (the reference)."""
        n = len(xy_pred)
        st = self.settings
        hold = self._held_cusp if st.cusp_hold else None
        if self._template is None or len(self._template) != n:
            self._template = np.zeros((n, G.N_STAGE_PARAMS))
            self._template[:, G.M_LOS] = 1.0
            self._template[:, G.LOOK] = st.lookahead_m
            self._template[:, G.W_CTE] = st.cross_track_scale
        out = self._template.copy()
        wp = self.course.waypoints_m[min(self.active, self.course.n - 1)]
        # Around the active waypoint's place on the path (s_wp), where it has one: the cross-track
        # error weighs more (the acceptance circle is small and the path passes through its centre),
        # the lookahead is waypoint_lookahead_m, and from the acceptance circle's edge on (at least
        # waypoint_focus_m out) the plan is sailed forwards at the approach speed.
        k_wp = self.active - self._first_wp
        s_wp, zone = math.nan, -1.0
        if 0 <= k_wp < len(self._wp_j):
            s_wp = float(self.samples.s_m[self._wp_j[k_wp]])
            if st.approach_speed_m_s > 0.0:
                zone = max(st.waypoint_focus_m, float(self.course.radii_m[self.active]) + 0.35)
        native = self._native_path()
        if native is not None:
            v = native.vals
            v[0], v[1], v[2], v[6] = wp[0], wp[1], s_wp, zone
            self._held_cusp = native.refs(xy_pred, self._j, self.active, hold, out)
            return out
        # Stage by stage, each from the last one's projection on (one past a cusp it came to).
        js = np.empty(n, dtype=int)
        j = js[0] = self._j
        crossed = None
        for k in range(1, n):
            j, at_end = self._project(xy_pred[k], j)
            if not at_end and hold is not None and k >= hold[1] - 1:
                j, at_end = self._held(xy_pred[k], j, hold[0])
            js[k] = j
            if at_end:
                if crossed is None:
                    crossed = (j, k + 1)   # the cusp, and the first stage on the next leg
                j += 1
        self._held_cusp = crossed
        out[:, G.P0X:G.TY + 1] = self._xy_t[js]   # the sample's point and tangent (P0X, P0Y, TX, TY)
        out[:, G.WX:G.WY + 1] = wp
        ps = self._per_sample[js]   # direction, arc length, speed scale cruising and approaching
        out[:, G.DIR] = ps[:, 0]
        u_scale = ps[:, 2]
        if not math.isnan(s_wp):
            to_wp = np.abs(ps[:, 1] - s_wp)   # each stage's distance along the path
            near = to_wp < st.waypoint_focus_m
            if st.waypoint_focus > 1.0:
                out[near, G.W_CTE] *= st.waypoint_focus
            if st.waypoint_lookahead_m > 0.0:
                out[near, G.LOOK] = st.waypoint_lookahead_m
            if zone >= 0.0:
                u_scale = np.where(to_wp < zone, ps[:, 3], u_scale)
        out[:, G.U_SCALE] = u_scale
        return out
