"""The course planner: the fastest feasible path through every waypoint in turn.

The heading at each waypoint is free, and the best heading at one waypoint depends on the
whole course, so the planner chooses all of them together by dynamic programming (Viterbi)
over a discrete set of headings per waypoint. The cost of a leg between two poses is the
time of its fastest path: Dubins forwards only (``reverse=False``), or the Dubins and
Reeds-Shepp candidates of :func:`kbctrl.plan.reeds_shepp.leg_candidates` with the reversed
wave. The total is the minimum over the heading sets exactly (the brute force over all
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

Replanning is planning again from the vessel's pose through the waypoints that remain
(:meth:`CoursePlan.replan`). With 36 headings a 6-waypoint course plans in about 0.1-0.2 s
with reversing and 10-30 ms forwards only (2 shared cores).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import ArrayLike

from kbctrl.errors import UserError
from kbctrl.io import write_json
from kbctrl.model.geometry import ssa
from kbctrl.plan.path import Path, PathSamples
from kbctrl.plan.reeds_shepp import fastest_legs
from kbctrl.plan.turning import TurnLimits

DEFAULT_HEADINGS = 36
SAME_HEADING_RAD = 1e-9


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
        Distance travelled along the path where it passes each waypoint (m).
    waypoint_t_s : (n,) ndarray
        Planned time at each waypoint (s).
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
        """The objective the plan minimised (s): its time plus ``cusp_s`` per cusp."""
        return self.time_s + self.cusp_s * self.path.n_cusps

    def replan(self, pose: ArrayLike, from_waypoint: int) -> CoursePlan:
        """Plan again from ``pose`` through waypoints ``from_waypoint`` onwards, with the same settings.

        Raises
        ------
        UserError
            If no waypoint remains.
        """
        if not 0 <= from_waypoint < len(self.waypoints_m):
            raise UserError(f"replan: waypoint {from_waypoint} is not one of the course's "
                            f"{len(self.waypoints_m)}")
        return plan_course(pose, self.waypoints_m[from_waypoint:], self.limits, headings=self.n_headings,
                           reverse=self.reverse, cusp_s=self.cusp_s)

    def to_json(self, path: str | FilePath | None = None) -> dict:
        """The plan's numbers as a small dict; with a path, also written there as JSON."""
        data = {"planned_time_s": self.time_s, "length_m": self.length_m,
                "reverse_length_m": self.reverse_length_m, "n_cusps": self.path.n_cusps,
                "word": self.path.word, "plan_s": self.plan_s, "n_headings": self.n_headings,
                "reverse": self.reverse, "cusp_s": self.cusp_s,
                "cost_s": self.cost_s, "start": list(self.start),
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
                headings: int = DEFAULT_HEADINGS, reverse: bool = True, cusp_s: float = 0.0) -> CoursePlan:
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

    Returns
    -------
    CoursePlan

    Raises
    ------
    UserError
        For a malformed start pose or waypoints, fewer than 4 headings or a negative cusp charge.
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
    reverse = bool(reverse and limits.can_reverse)
    sets = heading_sets(start[:2], wps, int(headings), reverse)

    # Every leg's pose pairs in one batch: start -> waypoint 0, then all heading pairs of each leg.
    starts, goals, shapes = [start[None, :]], [np.c_[np.tile(wps[0], (len(sets[0]), 1)), sets[0]]], [(1, len(sets[0]))]
    for i in range(1, len(wps)):
        a, b = sets[i - 1], sets[i]
        starts.append(np.c_[np.tile(wps[i - 1], (len(a) * len(b), 1)), np.repeat(a, len(b))])
        goals.append(np.c_[np.tile(wps[i], (len(a) * len(b), 1)), np.tile(b, len(a))])
        shapes.append((len(a), len(b)))
    starts[0] = np.repeat(starts[0], len(sets[0]), axis=0)
    pair_start = np.concatenate(starts)
    best = fastest_legs(pair_start, np.concatenate(goals), limits, reverse, cusp_s=cusp_s, by_ends=True)
    offsets = np.cumsum([0] + [r * c for r, c in shapes])
    # cost[i][f, l, a, b]: leg i from heading a to heading b, leaving in direction f and
    # arriving in direction l (0 forwards, 1 backwards).
    cost = [best.time_s[:, o:o + r * c].reshape(2, 2, r, c) for o, (r, c) in zip(offsets, shapes)]

    # Viterbi over (arrival direction, heading): value[l, b] = fastest time to waypoint i
    # arriving with heading b in direction l, a cusp at the waypoint charged cusp_s.
    value = cost[0][:, :, 0, :].min(axis=0)
    first_dir = cost[0][:, :, 0, :].argmin(axis=0)
    charge = cusp_s * (1.0 - np.eye(2))  # [arrival direction, departure direction]
    back = []
    for leg in cost[1:]:
        via = value[:, None, :] + charge[:, :, None]                  # [d, f, a]
        leave, came = via.min(axis=0), via.argmin(axis=0)             # [f, a]
        total = leave[:, None, :, None] + leg                         # [f, l, a, b]
        n_a, n_b = leg.shape[2], leg.shape[3]
        flat = total.transpose(1, 3, 0, 2).reshape(2, n_b, 2 * n_a)   # [l, b, (f, a)]
        arg = flat.argmin(axis=-1)
        f, a_ = arg // n_a, arg % n_a
        back.append((f, a_, came[f, a_]))
        value = np.take_along_axis(flat, arg[..., None], axis=-1)[..., 0]
    if not np.isfinite(value.min()):
        raise UserError("plan: no feasible path through the waypoints (with these limits)")
    arrive, head = np.unravel_index(int(np.argmin(value)), value.shape)
    states = [(int(arrive), int(head))]     # (arrival direction, heading) at each waypoint, last first
    leaves = []                             # departure direction of each leg, last first
    for f, a_, d in reversed(back):
        arr, b_ = states[-1]
        leaves.append(int(f[arr, b_]))
        states.append((int(d[arr, b_]), int(a_[arr, b_])))
    leaves.append(int(first_dir[states[-1]]))
    states.reverse()
    leaves.reverse()

    legs = []
    for i, ((arr, j), f0) in enumerate(zip(states, leaves)):
        k = offsets[i] + (j if i == 0 else states[i - 1][1] * shapes[i][1] + j)
        cls = 2 * f0 + arr
        legs.append(Path.from_word(pair_start[k], str(best.word[cls, k]), best.lengths_m[cls, k],
                                   float(best.radius_m[cls, k]), limits))
    chosen = [j for _, j in states]
    path = Path.concat(legs)
    return CoursePlan(path=path, start=(float(start[0]), float(start[1]), float(start[2])), waypoints_m=wps.copy(),
                      headings_rad=np.array([sets[i][j] for i, j in enumerate(chosen)]),
                      waypoint_s_m=np.cumsum([leg.length_m for leg in legs]),
                      waypoint_t_s=np.cumsum([leg.time_s for leg in legs]),
                      plan_s=time.perf_counter() - t0, n_headings=int(headings), reverse=reverse,
                      cusp_s=float(cusp_s))


def plan_course_in_current(start_pose: ArrayLike, waypoints: ArrayLike, limits: TurnLimits, current_ne: ArrayLike,
                           *, headings: int = DEFAULT_HEADINGS, reverse: bool = True, cusp_s: float = 0.0,
                           iterations: int = 6, tol_s: float = 0.05) -> CoursePlan:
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
    start_pose, waypoints, limits, headings, reverse, cusp_s :
        As in :func:`plan_course`; ``limits`` in still water.
    current_ne : (2,) array_like
        The current (north, east) in m/s, slower than the reverse speed for reversing to stay
        useful (the water-frame plan is feasible whatever its speed).
    iterations : int
        At most this many re-plans for the arrival times.
    tol_s : float
        Their convergence tolerance (s).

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
    plan = plan_course(start_pose, wps, limits, headings=headings, reverse=reverse, cusp_s=cusp_s)
    if np.hypot(*c) > 0.0:
        for _ in range(iterations):
            t_new = plan.waypoint_t_s
            if np.max(np.abs(t_new - t_i)) < tol_s:
                break
            t_i = t_new
            plan = plan_course(start_pose, wps - c[None, :] * t_i[:, None], limits, headings=headings,
                               reverse=reverse, cusp_s=cusp_s)
    return dataclasses.replace(plan, waypoints_m=wps.copy(), current_ne=(float(c[0]), float(c[1])),
                               plan_s=time.perf_counter() - t0)
