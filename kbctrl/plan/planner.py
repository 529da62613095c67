"""The course planner: the fastest feasible path through every waypoint in turn.

The heading at each waypoint is free, and the best heading at one waypoint depends on the
whole course, so the planner chooses all of them together by dynamic programming (Viterbi)
over a discrete set of headings per waypoint. The cost of a leg between two poses is the
time of its fastest path: Dubins forwards only (``reverse=False``), or with the reversed wave
the candidates of :func:`kbctrl.plan.reeds_shepp.leg_candidates` (Dubins, backing along a
straight between forward arcs, and where the limits allow backing turns, backwards Dubins and
Reeds-Shepp). The total is the minimum over the heading sets exactly (the brute force over all
heading combinations gives the same); the heading grid is the approximation.

Each waypoint's set holds ``headings`` evenly spaced headings and, always, the directions of
the straight lines from the previous point and to the next waypoint and their bisector
(with reversing also those plus pi, the headings of backing along them), so that collinear
waypoints are passed straight and a corner can be cut symmetrically. The last heading is
free: its waypoint's set is searched like the others. Where a lane is narrower than the
turning circle the words themselves give the bulb (a forward CCC loop) or the cusps.

Cusps. With ``cusp_s > 0`` each change of direction, within a leg or at a waypoint, is
charged that time in the objective (the state of the dynamic programme is then the heading
and the direction of arrival), so that the plan does not buy a second with a cusp of a few
centimetres. Stopping from 0.14 m/s and reaching the reverse speed costs the model about
3 s more than an instantaneous reversal. The plan's ``time_s`` stays the path's time at the
limits' speeds either way.

Straights through the waypoints. With ``pass_straight_m = d > 0`` the path passes each
waypoint on a straight of length d centred on it, in the direction of travel through it (the
chosen heading forwards, the heading + pi backing), so that a vessel whose yaw rate takes
time to build up has settled on the line before the waypoint; the last waypoint's straight
is the half before it. The direction of passing then moves the legs' ends, so it is part of
the state of the dynamic programme, and with reversing the legs' batch is four times larger.

Passing off centre. A waypoint counts once the vessel is inside its circle, not at its
centre; with ``pass_within_m = r > 0`` the path may pass each waypoint up to r to either side
of it. After the search at the centres, a second search takes, at each waypoint, the headings
within 20 deg of the one chosen there (every 10 deg) and the lateral offsets -r, 0 and r
(towards starboard positive): the pose pairs of those alone, 5-45 % more planning time on
random tank courses.
The centre and the first heading are among the candidates, so the second plan's objective is
never worse. The plan's ``waypoint_s_m`` and ``waypoint_t_s`` are then where it passes, and
its ``pass_offsets_m`` how far off the centres.

Replanning is planning again from the vessel's pose through the waypoints that remain
(:meth:`CoursePlan.replan`). With 36 headings a 6-waypoint course plans in about 0.1 s
with reversing and 10-20 ms forwards only (2 shared cores); with straights through the
waypoints about 0.5 s with reversing and the same forwards only.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import ArrayLike

from kbctrl.errors import UserError
from kbctrl.io import write_json
from kbctrl.model.geometry import ssa
from kbctrl.plan.path import Path, PathSamples, Segment
from kbctrl.plan.reeds_shepp import fastest_legs
from kbctrl.plan.turning import TurnLimits

DEFAULT_HEADINGS = 36
SAME_HEADING_RAD = 1e-9
# The second search of a plan that may pass off centre (pass_within_m): the headings near each
# chosen one, and the offsets as fractions of the waypoint's pass_within_m.
NEAR_HEADINGS_RAD = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])
OFFSET_FRACTIONS = np.array([-1.0, 0.0, 1.0])


def _starboard(heading_rad: np.ndarray) -> np.ndarray:
    """The unit vectors (n, 2; north, east) to starboard of each heading: where an offset moves a pass."""
    return np.c_[-np.sin(heading_rad), np.cos(heading_rad)]


@dataclass(frozen=True)
class CoursePlan:
    """A planned course: one path from the start through every waypoint.

    Attributes
    ----------
    path : Path
        The whole course; its samples (:meth:`Path.sample`) are what a tracker follows.
    start : tuple of float
        The pose planned from (x_m, y_m, psi_rad).
    waypoints_m : (n, 2) ndarray
        The waypoints (north, east) in m.
    headings_rad : (n,) ndarray
        The vessel's heading chosen at each waypoint, in [-pi, pi).
    waypoint_s_m : (n,) ndarray
        Distance travelled along the path where it passes each waypoint (m): with
        ``pass_straight_m`` the middle of the waypoint's straight (the end of the last
        waypoint's half straight).
    waypoint_t_s : (n,) ndarray
        Planned time at each waypoint (s), likewise.
    plan_s : float
        Wall time the planning took (s).
    n_headings : int
        The evenly spaced headings per waypoint it searched (besides the line headings).
    reverse : bool
        Whether reversing was allowed.
    cusp_s : float
        The time charged per cusp in the objective (s).
    current_ne : tuple of float
        The uniform current (north, east, m/s) the plan was made for
        (:func:`plan_course_in_current`): ``path`` is then in the frame of the water, and
        :meth:`ground_samples` gives the path over ground.
    pass_straight_m : float
        The length of the straight the path passes each waypoint on (m; 0 for none, see
        :func:`plan_course`).
    pass_within_m : (n,) ndarray or None
        How far off its centre the path could pass each waypoint (m; None: through the centres).
    pass_offsets_m : (n,) ndarray or None
        How far off it passes (m, towards starboard of the heading at the waypoint positive;
        None: through the centres).
    start_direction : float
        How the vessel moved at the start (1 forwards, -1 backing, 0 at rest; see
        :func:`plan_course`).
    """

    path: Path
    start: tuple[float, float, float]
    waypoints_m: np.ndarray
    headings_rad: np.ndarray
    waypoint_s_m: np.ndarray
    waypoint_t_s: np.ndarray
    plan_s: float
    n_headings: int
    reverse: bool
    cusp_s: float = 0.0
    current_ne: tuple[float, float] = (0.0, 0.0)
    pass_straight_m: float = 0.0
    pass_within_m: np.ndarray | None = None
    pass_offsets_m: np.ndarray | None = None
    start_direction: float = 0.0

    @property
    def pass_points_m(self) -> np.ndarray:
        """Where the path passes each waypoint ((n, 2), north, east in m): the centres moved by
        ``pass_offsets_m`` to starboard of ``headings_rad``."""
        if self.pass_offsets_m is None:
            return self.waypoints_m.copy()
        return self.waypoints_m + self.pass_offsets_m[:, None] * _starboard(self.headings_rad)

    def ground_samples(self, ds_m: float) -> PathSamples:
        """The path over ground, sampled every ``ds_m`` of the water-frame path.

        Each sample moves by ``c t`` (the drift of the water until the plan gets there); the
        course is the direction of the ground velocity ``v d + c``, with ``d`` the direction of
        travel through the water and ``v`` the limits' speed for it. The curvature stays the
        water frame's. Without a current, the path's own samples.
        """
        sm = self.path.sample(ds_m)
        c = np.asarray(self.current_ne, dtype=float)
        if not np.any(c):
            return sm
        lim = self.limits
        v = np.where(sm.direction > 0, lim.v_forward_m_s, lim.v_reverse_m_s)
        vn = v * np.cos(sm.course_rad) + c[0]
        ve = v * np.sin(sm.course_rad) + c[1]
        course = np.unwrap(np.arctan2(ve, vn))
        return dataclasses.replace(sm, x_m=sm.x_m + c[0] * sm.t_s, y_m=sm.y_m + c[1] * sm.t_s, course_rad=course)

    @property
    def limits(self) -> TurnLimits:
        return self.path.limits

    @property
    def time_s(self) -> float:
        """Planned time of the whole course (s): the ``planned_time_s`` of a run."""
        return self.path.time_s

    @property
    def length_m(self) -> float:
        """Distance travelled, forwards and backwards (m)."""
        return self.path.length_m

    @property
    def reverse_length_m(self) -> float:
        """Distance travelled backwards (m)."""
        return self.path.reverse_length_m

    @property
    def cost_s(self) -> float:
        """The objective the plan minimised (s): its time plus ``cusp_s`` per cusp, and the
        fraction of it for setting off against the start's motion (``start_direction``)."""
        first = next((sg.direction for sg in self.path.segments if sg.length_m > 0.0), 1)
        against = max(0.0, -self.start_direction) if first > 0 else max(0.0, self.start_direction)
        return self.time_s + self.cusp_s * (self.path.n_cusps + against)

    def replan(self, pose: ArrayLike, from_waypoint: int, start_direction: float = 0.0) -> CoursePlan:
        """Plan again from ``pose`` through waypoints ``from_waypoint`` onwards, with the same settings
        (``start_direction``: the vessel's motion there, as in :func:`plan_course`).

        Raises
        ------
        UserError
            If no waypoint remains.
        """
        if not 0 <= from_waypoint < len(self.waypoints_m):
            raise UserError(f"replan: waypoint {from_waypoint} is not one of the course's "
                            f"{len(self.waypoints_m)}")
        within = None if self.pass_within_m is None else self.pass_within_m[from_waypoint:]
        return plan_course(pose, self.waypoints_m[from_waypoint:], self.limits, headings=self.n_headings,
                           reverse=self.reverse, cusp_s=self.cusp_s, pass_straight_m=self.pass_straight_m,
                           pass_within_m=0.0 if within is None else within, start_direction=start_direction)

    def to_json(self, path: str | FilePath | None = None) -> dict:
        """The plan's numbers as a small dict; with a path, also written there as JSON."""
        data = {"planned_time_s": self.time_s, "length_m": self.length_m,
                "reverse_length_m": self.reverse_length_m, "n_cusps": self.path.n_cusps,
                "word": self.path.word, "plan_s": self.plan_s, "n_headings": self.n_headings,
                "reverse": self.reverse, "cusp_s": self.cusp_s, "pass_straight_m": self.pass_straight_m,
                "pass_offsets_m": None if self.pass_offsets_m is None else self.pass_offsets_m.tolist(),
                "cost_s": self.cost_s, "start": list(self.start), "start_direction": self.start_direction,
                "waypoints_m": self.waypoints_m.tolist(),
                "headings_deg": np.degrees(self.headings_rad).tolist(),
                "waypoint_s_m": self.waypoint_s_m.tolist(), "waypoint_t_s": self.waypoint_t_s.tolist(),
                "limits": self.limits.to_json()}
        if path is not None:
            write_json(path, data)
        return data


def _direction(a: np.ndarray, b: np.ndarray) -> float | None:
    d = b - a
    return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1e-9 else None


def heading_sets(start_xy: ArrayLike, waypoints_m: ArrayLike, n_headings: int,
                 reverse: bool) -> list[np.ndarray]:
    """The headings searched at each waypoint (rad, in [-pi, pi), without repeats).

    Parameters
    ----------
    start_xy : (2,) array_like
        Where the course starts (m).
    waypoints_m : (n, 2) array_like
    n_headings : int
        Evenly spaced headings, from north.
    reverse : bool
        Also the line headings plus pi.

    Returns
    -------
    list of ndarray
        One array per waypoint: the even headings, the directions of the lines from the
        previous point and to the next waypoint, and their bisector.
    """
    pts = np.vstack([np.asarray(start_xy, dtype=float).reshape(1, 2), np.asarray(waypoints_m, dtype=float)])
    even = ssa(np.arange(n_headings) * (2.0 * math.pi / n_headings))
    sets = []
    for i in range(1, len(pts)):
        lines = [h for h in (_direction(pts[i - 1], pts[i]),
                             _direction(pts[i], pts[i + 1]) if i + 1 < len(pts) else None) if h is not None]
        if len(lines) == 2:
            lines.append(lines[0] + 0.5 * float(ssa(lines[1] - lines[0])))
        if reverse:
            lines += [h + math.pi for h in lines]
        cand = np.concatenate([even, ssa(np.asarray(lines, dtype=float))]) if lines else even
        cand = np.sort(cand)
        gaps = np.abs(ssa(np.diff(np.r_[cand, cand[0]])))
        sets.append(cand[gaps > SAME_HEADING_RAD] if len(cand) > 1 else cand)
    return sets


def plan_course(start_pose: ArrayLike, waypoints: ArrayLike, limits: TurnLimits, *,
                headings: int = DEFAULT_HEADINGS, reverse: bool = True, cusp_s: float = 0.0,
                pass_straight_m: float = 0.0, heading_sets_rad: Sequence[ArrayLike] | None = None,
                pass_within_m: float | ArrayLike = 0.0, offset_sets_m: Sequence[ArrayLike] | None = None,
                start_direction: float = 0.0) -> CoursePlan:
    """The fastest path from a pose through every waypoint in turn.

    Parameters
    ----------
    start_pose : (3,) array_like
        (x_m, y_m, psi_rad): the course's start, or the vessel's pose when replanning.
    waypoints : (n, 2) array_like
        North, east (m), n >= 1.
    limits : TurnLimits
        Radii and speeds (:func:`kbctrl.plan.turning.turn_limits`, optionally
        :func:`kbctrl.plan.turning.with_current`).
    headings : int
        Evenly spaced headings per waypoint (>= 4); the line headings are always added.
        On the test-tank courses 36 (10 deg) plans within 0.2-0.7 % on average (2 % at
        most) of the time with 144, in a twentieth of the wall time.
    reverse : bool
        Allow the reversed wave (with limits that allow it): Reeds-Shepp legs.
    cusp_s : float
        Time charged for each cusp (s, >= 0) in the plan's objective, within a leg or at a
        waypoint: what stopping and reversing the wave costs beyond the path's time. 0 plans
        the fastest path at the limits' speeds (the reference time); a few seconds keeps the
        plan from buying a second with a cusp of a few centimetres.
    pass_straight_m : float
        Length d (m, >= 0) of a straight the path passes each waypoint on, centred on it
        along the heading chosen for it, or along the heading + pi where the waypoint is
        passed backing (the straight runs in the direction of travel): the leg into the
        waypoint ends d/2 before it, the leg out starts d/2 after it. The last waypoint's
        straight is the half before it: the path still ends at the last waypoint, and
        ``time_s`` is still the time to reach it.
        The direction of passing is then part of the state of the dynamic programme, and a
        cusp where a straight begins or ends is charged ``cusp_s`` like any other. 0 (the
        default) plans as without the option.
    heading_sets_rad : sequence of array_like, optional
        The headings (rad) searched at each waypoint, one non-empty set per waypoint, in
        place of :func:`heading_sets` (``headings`` is then unused): a single heading fixes the
        heading the vessel passes that waypoint at.
    start_direction : float
        How the vessel moves at the start, in [-1, 1]: 1 swimming forwards at the plan's speed,
        -1 backing at its backing speed, 0 at rest (between: that fraction of the speed). A
        path that sets off the other way begins with a cusp, charged ``cusp_s`` times the
        fraction: a replan under way weighs the reversal its first leg asks for, as any other
        cusp. 0 (the default) charges none, as from rest.

    Returns
    -------
    CoursePlan

    Raises
    ------
    UserError
        For a malformed start pose or waypoints, fewer than 4 headings, a negative cusp charge, a
        start direction outside [-1, 1],
        a negative or infinite straight, heading or offset sets that are not one non-empty set of
        finite values per waypoint, or a pass_within_m that is negative, not finite or not one per
        waypoint.
    """
    t0 = time.perf_counter()
    start = np.asarray(start_pose, dtype=float).ravel()
    wps = np.asarray(waypoints, dtype=float)
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise UserError(f"plan: the start pose must be three finite numbers (x, y, psi), got {start_pose!r}")
    if wps.ndim != 2 or wps.shape[1] != 2 or len(wps) == 0 or not np.all(np.isfinite(wps)):
        raise UserError(f"plan: waypoints must be an (n, 2) array of finite numbers, n >= 1, got shape {wps.shape}")
    if int(headings) != headings or headings < 4:
        raise UserError(f"plan: at least 4 headings per waypoint, got {headings!r}")
    if not cusp_s >= 0.0:
        raise UserError(f"plan: the cusp charge must not be negative, got {cusp_s!r} s")
    if not -1.0 <= start_direction <= 1.0:
        raise UserError(f"plan: the start direction must be in [-1, 1] (1 forwards, -1 backing), "
                        f"got {start_direction!r}")
    reverse = bool(reverse and limits.can_reverse)
    if not (0.0 <= pass_straight_m < math.inf):
        raise UserError(f"plan: the straight through each waypoint must be finite and not negative, "
                        f"got {pass_straight_m!r} m")
    d = float(pass_straight_m)
    within = np.asarray(pass_within_m, dtype=float)
    if within.ndim > 1 or (within.ndim == 1 and len(within) != len(wps)) or not np.all(np.isfinite(within)) \
            or np.any(within < 0.0):
        raise UserError(f"plan: pass_within_m must be one finite distance >= 0 (m), or one per waypoint "
                        f"({len(wps)}), got {pass_within_m!r}")
    within = np.broadcast_to(within, (len(wps),)).copy()
    if offset_sets_m is None and np.any(within > 0.0):
        # The second search (the module's notes): near the first plan's headings, or over the given ones.
        if heading_sets_rad is None:
            first = plan_course(start, wps, limits, headings=headings, reverse=reverse, cusp_s=cusp_s,
                                pass_straight_m=d, start_direction=start_direction)
            heading_sets_rad = [h + NEAR_HEADINGS_RAD for h in first.headings_rad]
        plan = plan_course(start, wps, limits, headings=headings, reverse=reverse, cusp_s=cusp_s,
                           pass_straight_m=d, heading_sets_rad=heading_sets_rad,
                           offset_sets_m=[w * OFFSET_FRACTIONS for w in within], start_direction=start_direction)
        return dataclasses.replace(plan, plan_s=time.perf_counter() - t0, pass_within_m=within)
    if heading_sets_rad is None:
        sets = heading_sets(start[:2], wps, int(headings), reverse)
    else:
        sets = [np.unique(ssa(np.atleast_1d(np.asarray(h, dtype=float)).ravel())) for h in heading_sets_rad]
        if len(sets) != len(wps) or any(len(h) == 0 or not np.all(np.isfinite(h)) for h in sets):
            raise UserError(f"plan: one non-empty set of finite headings per waypoint ({len(wps)}), "
                            f"got {len(sets)} sets")
    lateral = None
    if offset_sets_m is not None:
        o_sets = [np.unique(np.atleast_1d(np.asarray(o, dtype=float)).ravel()) for o in offset_sets_m]
        if len(o_sets) != len(wps) or any(len(o) == 0 or not np.all(np.isfinite(o)) for o in o_sets):
            raise UserError(f"plan: one non-empty set of finite offsets per waypoint ({len(wps)}), "
                            f"got {len(o_sets)} sets")
        # Every heading with every offset: the candidates' headings and offsets, side by side.
        lateral = [np.tile(o, len(h)) for h, o in zip(sets, o_sets)]
        sets = [np.repeat(h, len(o)) for h, o in zip(sets, o_sets)]
    n_wp = len(wps)
    # The directions the vessel can pass a waypoint in, as the state of the dynamic programme
    # (0 forwards, 1 backing). Without a straight the state is the direction of arrival and the
    # waypoint's pose does not depend on it; with one, the straight's direction moves the pose.
    n_state = 2 if (d == 0.0 or reverse) else 1
    n_geo = 1 if d == 0.0 else n_state
    signs = np.array([1.0, -1.0])[:n_geo]
    entry, leave_pose = [], []   # [i]: (n_geo, n_i, 3) poses where the leg into / out of waypoint i ends / starts
    for i, h in enumerate(sets):
        pose = np.c_[np.tile(wps[i], (len(h), 1)), h]
        if lateral is not None:
            pose[:, :2] += lateral[i][:, None] * _starboard(h)
        if d == 0.0:
            entry.append(pose[None])
            leave_pose.append(pose[None])
            continue
        before, after = 0.5 * d, (0.0 if i == n_wp - 1 else 0.5 * d)
        travel = signs[:, None, None] * np.c_[np.cos(h), np.sin(h)][None]          # (n_geo, n_i, 2)
        ends = np.broadcast_to(pose, (n_geo,) + pose.shape)
        entry.append(np.concatenate([ends[..., :2] - before * travel, ends[..., 2:]], axis=-1))
        leave_pose.append(np.concatenate([ends[..., :2] + after * travel, ends[..., 2:]], axis=-1))

    # Every leg's pose pairs in one batch, ordered (state leaving, state arriving, heading
    # leaving, heading arriving): start -> waypoint 0, then all pairs of each leg.
    origins = [start[None, None, :]] + leave_pose[:-1]
    starts, goals, shapes = [], [], []
    for i in range(n_wp):
        a, b = origins[i], entry[i]                                   # (ga, n_a, 3), (gb, n_b, 3)
        ga, n_a, gb, n_b = a.shape[0], a.shape[1], b.shape[0], b.shape[1]
        starts.append(np.broadcast_to(a[:, None, :, None, :], (ga, gb, n_a, n_b, 3)).reshape(-1, 3))
        goals.append(np.broadcast_to(b[None, :, None, :, :], (ga, gb, n_a, n_b, 3)).reshape(-1, 3))
        shapes.append((ga, gb, n_a, n_b))
    pair_start = np.concatenate(starts)
    best = fastest_legs(pair_start, np.concatenate(goals), limits, reverse, cusp_s=cusp_s, by_ends=True)
    offsets = np.cumsum([0] + [int(np.prod(s)) for s in shapes])
    # cost[i][ga, gb, f, l, a, b]: leg i from state ga, heading a to state gb, heading b,
    # leaving in direction f and arriving in direction l (0 forwards, 1 backwards).
    cost = [best.time_s[:, o:o + int(np.prod(s))].reshape((2, 2) + s).transpose(2, 3, 0, 1, 4, 5)
            for o, s in zip(offsets, shapes)]

    # Viterbi over (state, heading): value[e, b] = fastest time through waypoint i with
    # heading b in state e, a cusp between a leg and the waypoint charged cusp_s.
    charge = cusp_s * (1.0 - np.eye(2))  # [direction before, direction after]
    if d == 0.0:
        match = np.where(np.eye(2) > 0, 0.0, math.inf)   # [l, e]: the state is the direction of arrival
        straight = np.zeros(2)
    else:
        match = charge[:, :n_state]                       # [l, e]: a cusp where the straight begins
        straight = d / np.array([limits.v_forward_m_s, limits.v_reverse_m_s])[:n_state]
    # Leaving the start forwards (0) or backing (1): a cusp first where the vessel moves the other way.
    sd = float(start_direction)
    value, leave_charge = np.zeros((1, 1)), cusp_s * np.array([[max(0.0, -sd), max(0.0, sd)]])
    back = []
    for i, leg in enumerate(cost):
        step = _viterbi_step(value, leave_charge, leg, match, straight * (0.5 if i == n_wp - 1 else 1.0))
        value = step[0]
        back.append(step[1:])
        leave_charge = charge[:n_state]
    if not np.isfinite(value.min()):
        raise UserError("plan: no feasible path through the waypoints (with these limits)")
    state, head = (int(v) for v in np.unravel_index(int(np.argmin(value)), value.shape))
    picks = []   # per leg, last first: (state leaving, state arriving, f, l, heading leaving, heading arriving)
    for i in range(n_wp - 1, -1, -1):
        prev_state, g_a, f, l_, a_ = (int(arr[state, head]) for arr in back[i])
        picks.append((prev_state, state, g_a, f, l_, a_, head))
        state, head = prev_state, a_
    picks.reverse()

    pieces, s_wp, t_wp = [], [], []
    s_run = t_run = 0.0
    for i, (_, st, g_a, f, l_, a_, b_) in enumerate(picks):
        ga, gb, n_a, n_b = shapes[i]
        g_b = st if gb > 1 else 0
        k = offsets[i] + ((g_a * gb + g_b) * n_a + a_) * n_b + b_
        cls = 2 * f + l_
        leg_path = Path.from_word(pair_start[k], str(best.word[cls, k]), best.lengths_m[cls, k],
                                  float(best.radius_m[cls, k]), limits)
        pieces.append(leg_path)
        s_run += leg_path.length_m
        t_run += leg_path.time_s
        if d == 0.0:
            s_wp.append(s_run)
            t_wp.append(t_run)
            continue
        last = i == n_wp - 1
        run = Path(tuple(entry[i][g_b, b_]), (Segment("S", 0.5 * d if last else d, 1 if st == 0 else -1),), limits)
        pieces.append(run)
        s_wp.append(s_run + 0.5 * d)
        t_wp.append(t_run + (run.time_s if last else 0.5 * run.time_s))
        s_run += run.length_m
        t_run += run.time_s
    path = Path.concat(pieces)
    return CoursePlan(path=path, start=(float(start[0]), float(start[1]), float(start[2])), waypoints_m=wps.copy(),
                      headings_rad=np.array([sets[i][p[-1]] for i, p in enumerate(picks)]),
                      waypoint_s_m=np.array(s_wp), waypoint_t_s=np.array(t_wp),
                      plan_s=time.perf_counter() - t0, n_headings=int(headings), reverse=reverse,
                      cusp_s=float(cusp_s), pass_straight_m=d, start_direction=sd,
                      pass_within_m=None if lateral is None else np.array([np.abs(o).max() for o in lateral]),
                      pass_offsets_m=None if lateral is None else np.array([lateral[i][p[-1]]
                                                                            for i, p in enumerate(picks)]))


def _viterbi_step(value: np.ndarray, leave_charge: np.ndarray, leg: np.ndarray, match: np.ndarray,
                  straight: np.ndarray) -> tuple[np.ndarray, ...]:
    """One waypoint of the dynamic programme.

    Parameters
    ----------
    value : (E, A) ndarray
        Fastest time through the previous waypoint (or the start, E = A = 1) in each state and heading.
    leave_charge : (E, 2) ndarray
        The charge for leaving a state in each direction (a cusp).
    leg : (G_a, G_b, 2, 2, A, B) ndarray
        The leg's time by the states it leaves and reaches (G = 1 where the poses do not
        depend on the state), the direction it leaves and arrives in, and the headings.
    match : (2, E') ndarray
        The charge for arriving in a direction at a waypoint passed in a state.
    straight : (E',) ndarray
        The time of the straight through the waypoint in each state.

    Returns
    -------
    value : (E', B) ndarray
        Fastest time through this waypoint in each state and heading.
    came, state_a, leave, arrive, heading_a : (E', B) ndarrays of int
        The choice behind each: the previous state, the leg's index of it (0 where the leg's
        poses do not depend on it), the leg's directions and the previous heading.
    """
    n_e, n_a = value.shape
    via = value[:, None, :] + leave_charge[:, :, None]                           # [e, f, a]
    if leg.shape[0] == 1:
        # The leg does not depend on the previous state: the best one for each (f, a) first.
        out, came = via.min(axis=0)[None], via.argmin(axis=0)[None]             # [1, f, a]
    else:
        out, came = via, np.broadcast_to(np.arange(n_e)[:, None, None], via.shape)
    total = out[:, None, :, None, :, None] + leg                                 # [ga, gb, f, l, a, b]
    total = total + match.T[None, :, None, :, None, None] + straight[None, :, None, None, None, None]
    n_ga, n_e2, n_b = leg.shape[0], match.shape[1], leg.shape[-1]
    total = np.broadcast_to(total, (n_ga, n_e2, 2, 2, n_a, n_b))
    flat = total.transpose(1, 5, 0, 2, 3, 4).reshape(n_e2, n_b, -1)              # [e', b, (ga, f, l, a)]
    arg = flat.argmin(axis=-1)
    g_a, f, l_, a_ = np.unravel_index(arg, (n_ga, 2, 2, n_a))
    return (np.take_along_axis(flat, arg[..., None], axis=-1)[..., 0], came[g_a, f, a_], g_a, f, l_, a_)


SETTLE_ITERATIONS = 30
"""Iterations of a plan in a current with its headings held (:func:`plan_course_in_current`)."""


def plan_course_in_current(start_pose: ArrayLike, waypoints: ArrayLike, limits: TurnLimits, current_ne: ArrayLike,
                           *, headings: int = DEFAULT_HEADINGS, reverse: bool = True, cusp_s: float = 0.0,
                           pass_straight_m: float = 0.0, iterations: int = 6, tol_s: float = 0.05,
                           pass_within_m: float | ArrayLike = 0.0, start_direction: float = 0.0) -> CoursePlan:
    """The fastest path through the waypoints in a uniform current, planned in the frame of the water.

    In the frame that drifts with a uniform current c the vessel is the plain car-like body
    (it swims at its own speeds and turning radii through the water), but a waypoint fixed
    over ground drifts by ``-c t``: the plan must meet waypoint i where it is at the time
    t_i the plan reaches it. The arrival times depend on the plan, so the planner iterates:
    plan in the water frame with each waypoint moved by ``-c t_i`` (t_i from the previous
    plan, 0 at first) until the arrival times change by less than ``tol_s``. Over ground the
    path is then ``x_water(s) + c t(s)`` (:meth:`CoursePlan.ground_samples`): the trochoids a
    vessel turning at its full rate really sails, so no radius margin is needed for the current.

    Parameters
    ----------
    start_pose, waypoints, limits, headings, reverse, cusp_s, pass_straight_m, pass_within_m :
        As in :func:`plan_course`; ``limits`` in still water. The straights are straight in
        the water and so over ground too (the current only adds a constant velocity), each
        passing its waypoint at the time planned for the waypoint's centre.
    current_ne : (2,) array_like
        The current (north, east) in m/s, slower than the reverse speed for reversing to stay
        useful (the water-frame plan is feasible whatever its speed).
    start_direction : float
        As in :func:`plan_course`, for the vessel's motion through the water.
    iterations : int
        At most this many free re-plans for the arrival times; then up to
        ``SETTLE_ITERATIONS`` more with each waypoint's heading held at the last plan's.
    tol_s : float
        Their convergence tolerance (s): the plan's own arrival time at each waypoint within
        this of the time the waypoint was moved for, so that over ground it passes within
        ``|c| tol_s`` of every waypoint.

    Returns
    -------
    CoursePlan
        Planned in the water frame, with ``current_ne`` set; its ``waypoints_m`` are the ground
        waypoints and ``time_s`` the true time.
    """
    c = np.asarray(current_ne, dtype=float).reshape(2)
    wps = np.atleast_2d(np.asarray(waypoints, dtype=float))
    t0 = time.perf_counter()
    t_i = np.zeros(len(wps))
    plan = plan_course(start_pose, wps, limits, headings=headings, reverse=reverse, cusp_s=cusp_s,
                       pass_straight_m=pass_straight_m, pass_within_m=pass_within_m, start_direction=start_direction)
    if np.hypot(*c) > 0.0:
        # The search's choices are discrete: from one iteration to the next it may swap a waypoint's
        # heading or a leg's word, and the arrival times jump. Such a plan meets a waypoint where it
        # was at the times of the plan before, not at its own, and misses it over ground by the current
        # times the jump. So after ``iterations`` free ones the headings are held at the last plan's
        # and the times iterated on (a contraction, the current being slower than the vessel) until
        # the plan meets every waypoint at its own times; the plan returned is the one that comes
        # closest to that, measured over ground (|c| times the largest time error). On 100 random
        # tank courses in currents up to 0.06 m/s that is within 4 cm (1 of them over 2 cm), against
        # 34 cm (14 of 60 over 2 cm) before the headings were held.
        fixed = held_offsets = None
        best, best_err = plan, math.inf
        for k in range(iterations + SETTLE_ITERATIONS + 1):
            err = float(np.max(np.abs(plan.waypoint_t_s - t_i)))
            if err < best_err:
                best, best_err = plan, err
            if err < tol_s or k == iterations + SETTLE_ITERATIONS:
                break
            if k >= iterations and fixed is None:
                fixed = [[h] for h in plan.headings_rad]
                if plan.pass_offsets_m is not None:
                    held_offsets = [[o] for o in plan.pass_offsets_m]   # and the passes with them
            # Ten held iterations later still cycling (a leg's word or direction flipping): half steps.
            relax = 0.5 if k >= iterations + 10 else 1.0
            t_i = t_i + relax * (plan.waypoint_t_s - t_i)
            plan = plan_course(start_pose, wps - c[None, :] * t_i[:, None], limits, headings=headings,
                               reverse=reverse, cusp_s=cusp_s, pass_straight_m=pass_straight_m,
                               heading_sets_rad=fixed, pass_within_m=pass_within_m, offset_sets_m=held_offsets,
                               start_direction=start_direction)
        plan = best
    return dataclasses.replace(plan, waypoints_m=wps.copy(), current_ne=(float(c[0]), float(c[1])),
                               plan_s=time.perf_counter() - t0)
