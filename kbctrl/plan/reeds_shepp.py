"""Reeds-Shepp paths: forwards and backwards with the reversed wave, the fastest between two poses.

Reeds and Shepp ("Optimal paths for a car that goes both forwards and backwards", Pacific J.
Math. 145, 1990) showed that the shortest path for a vehicle of turning radius R that may
reverse is one of 48 words of the families CSC, CCC, CCCC, CCSC and CCSCC, each with its
"timeflip" (all directions reversed), "reflect" (port and starboard exchanged) and, for the
non-symmetric families, "backwards" (the word read from the goal). The closed forms are the
paper's formulas 8.1-8.11 with the corrections to 8.3/8.4 and 8.11 as in OMPL's
ReedsSheppStateSpace, in the mathematicians' frame, which on the NED numbers holds with L
and R exchanged (see :mod:`kbctrl.plan.dubins`). All of it is vectorised over pose pairs.

Time, not length. The knifebot backs at its own speed (0.17 m/s at f = -2 Hz against the
plan's 0.20 forwards; 0.084 against 0.14 in the benchmark's reference), so the planner wants
the fastest path: time = forward length / v_forward + backward length / v_reverse. Reeds and
Shepp's families are sufficient for the shortest path only; with unequal speeds the fastest
path may have another structure, so the minimum time over these candidates is a heuristic (an
upper bound on the optimal time). To make it a better one, the candidates also include the six
Dubins words swum wholly forwards and the six swum wholly backwards (with slow reversing a
forward CCC loop can beat any path with a cusp, and with ``v_reverse -> 0`` the answer tends to
the Dubins path), and the four that back along a straight between two forward arcs.

Two radii. The vessel's forward and reverse radii differ in the coupled fidelity (0.87 and
0.83 m). A Reeds-Shepp word mixes directions on one circle size, so its words use the larger
of the two (:attr:`TurnLimits.r_both_m`), feasible both ways; the all-forward Dubins words use
the forward radius and the all-backward ones the reverse radius, each its own tightest turn.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from kbctrl.plan.dubins import backing_straight_candidates, dubins_candidates, reverse_dubins_candidates
from kbctrl.plan.path import Path
from kbctrl.plan.turning import TurnLimits
from kbctrl.plan.words import Fastest, WordSet, as_poses, fastest, swap_sides

PI = math.pi
HALF_PI = 0.5 * math.pi
ZERO = 1e-10
"""Rounding allowed in the sign conditions of the closed forms (the end-pose check has the last word)."""


def _mod2pi(a):
    """Wrap to [-pi, pi) (the formulas' range, not [0, 2 pi))."""
    return (np.asarray(a) + PI) % (2.0 * PI) - PI


def _polar(x, y):
    return np.hypot(x, y), np.arctan2(y, x)


def _tau_omega(u, v, xi, eta, phi):
    delta = _mod2pi(u - v)
    A = np.sin(u) - np.sin(delta)
    B = np.cos(u) - np.cos(delta) - 1.0
    t1 = np.arctan2(eta * A - xi * B, xi * A + eta * B)
    t2 = 2.0 * (np.cos(delta) - np.cos(v) - np.cos(u)) + 3.0
    tau = np.where(t2 < 0.0, _mod2pi(t1 + PI), _mod2pi(t1))
    return tau, _mod2pi(tau - u + v - phi)


# Each formula gives (t, u, v, ok) for the goal (x, y, phi) in the start's frame, in radii,
# for the textbook word in its name (p: forwards, m: backwards).

def _lp_sp_lp(x, y, phi):  # 8.1
    u, t = _polar(x - np.sin(phi), y - 1.0 + np.cos(phi))
    v = _mod2pi(phi - t)
    return t, u, v, (t >= -ZERO) & (v >= -ZERO)


def _lp_sp_rp(x, y, phi):  # 8.2
    u1, t1 = _polar(x + np.sin(phi), y - 1.0 - np.cos(phi))
    u1 = u1 ** 2
    ok = u1 >= 4.0
    u = np.sqrt(np.clip(u1 - 4.0, 0.0, None))
    t = _mod2pi(t1 + np.arctan2(2.0, u))
    v = _mod2pi(t - phi)
    return t, u, v, ok & (t >= -ZERO) & (v >= -ZERO)


def _lp_rm_l(x, y, phi):  # 8.3/8.4, corrected
    u1, theta = _polar(x - np.sin(phi), y - 1.0 + np.cos(phi))
    ok = u1 <= 4.0
    u = -2.0 * np.arcsin(np.clip(0.25 * u1, -1.0, 1.0))
    t = _mod2pi(theta + 0.5 * u + PI)
    v = _mod2pi(phi - t + u)
    return t, u, v, ok & (t >= -ZERO) & (u <= ZERO)


def _lp_rup_lum_rm(x, y, phi):  # 8.7
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = 0.25 * (2.0 + np.hypot(xi, eta))
    ok = rho <= 1.0
    u = np.arccos(np.clip(rho, -1.0, 1.0))
    t, v = _tau_omega(u, -u, xi, eta, phi)
    return t, u, v, ok & (t >= -ZERO) & (v <= ZERO)


def _lp_rum_lum_rp(x, y, phi):  # 8.8
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = (20.0 - xi ** 2 - eta ** 2) / 16.0
    u = -np.arccos(np.clip(rho, -1.0, 1.0))
    ok = (rho >= 0.0) & (rho <= 1.0) & (u >= -HALF_PI)
    t, v = _tau_omega(u, u, xi, eta, phi)
    return t, u, v, ok & (t >= -ZERO) & (v >= -ZERO)


def _lp_rm_sm_lm(x, y, phi):  # 8.9
    rho, theta = _polar(x - np.sin(phi), y - 1.0 + np.cos(phi))
    ok = rho >= 2.0
    r = np.sqrt(np.clip(rho ** 2 - 4.0, 0.0, None))
    u = 2.0 - r
    t = _mod2pi(theta + np.arctan2(r, -2.0))
    v = _mod2pi(phi - HALF_PI - t)
    return t, u, v, ok & (t >= -ZERO) & (u <= ZERO) & (v <= ZERO)


def _lp_rm_sm_rm(x, y, phi):  # 8.10
    rho, theta = _polar(-(y - 1.0 - np.cos(phi)), x + np.sin(phi))
    ok = rho >= 2.0
    t = theta
    u = 2.0 - rho
    v = _mod2pi(t + HALF_PI - phi)
    return t, u, v, ok & (t >= -ZERO) & (u <= ZERO) & (v <= ZERO)


def _lp_rm_s_lm_rp(x, y, phi):  # 8.11, corrected
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho, _ = _polar(xi, eta)
    ok = rho >= 2.0
    u = 4.0 - np.sqrt(np.clip(rho ** 2 - 4.0, 0.0, None))
    t = _mod2pi(np.arctan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
    v = _mod2pi(t - phi)
    return t, u, v, ok & (u <= ZERO) & (t >= -ZERO) & (v >= -ZERO)


# (formula, textbook word, segment lengths from (t, u, v), whether the family has a "backwards" form)
_FAMILIES = (
    (_lp_sp_lp, "LSL", lambda t, u, v: (t, u, v), False),
    (_lp_sp_rp, "LSR", lambda t, u, v: (t, u, v), False),
    (_lp_rm_l, "LRL", lambda t, u, v: (t, u, v), True),
    (_lp_rup_lum_rm, "LRLR", lambda t, u, v: (t, u, -u, v), False),
    (_lp_rum_lum_rp, "LRLR", lambda t, u, v: (t, u, u, v), False),
    (_lp_rm_sm_lm, "LRSL", lambda t, u, v: (t, -HALF_PI + 0 * t, u, v), True),
    (_lp_rm_sm_rm, "LRSR", lambda t, u, v: (t, -HALF_PI + 0 * t, u, v), True),
    (_lp_rm_s_lm_rp, "LRSLR", lambda t, u, v: (t, -HALF_PI + 0 * t, u, -HALF_PI + 0 * t, v), False),
)


def reeds_shepp_candidates(start: ArrayLike, goal: ArrayLike, radius_m: float) -> WordSet:
    """The 48 Reeds-Shepp words between pose pairs, signed lengths in m (NaN where a word has no solution).

    Parameters
    ----------
    start, goal : (3,) or (N, 3) array_like
        Poses (x_m, y_m, psi_rad).
    radius_m : float
        The turning radius of every arc (m), forwards and backwards.

    Returns
    -------
    WordSet
    """
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    dx, dy = g[:, 0] - s[:, 0], g[:, 1] - s[:, 1]
    c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
    x, y = (c * dx + sn * dy) / radius_m, (-sn * dx + c * dy) / radius_m
    phi = g[:, 2] - s[:, 2]
    words: list[str] = []
    lengths: list[np.ndarray] = []
    with np.errstate(invalid="ignore"):
        for formula, word, build, has_backwards in _FAMILIES:
            frames = [(x, y, False)]
            if has_backwards:
                # The word read from the goal: the start as seen from the goal, mirrored.
                frames.append((x * np.cos(phi) + y * np.sin(phi), x * np.sin(phi) - y * np.cos(phi), True))
            for fx, fy, backwards in frames:
                for timeflip, reflect in ((False, False), (True, False), (False, True), (True, True)):
                    t, u, v, ok = formula(-fx if timeflip else fx, -fy if reflect else fy,
                                          -phi if timeflip != reflect else phi)
                    segs = np.stack(build(t, u, v), axis=-1)
                    if timeflip:
                        segs = -segs
                    w = swap_sides(word) if reflect else word
                    if backwards:
                        segs, w = segs[:, ::-1], w[::-1]
                    segs = np.where(ok[:, None], segs, np.nan)
                    words.append(swap_sides(w))  # textbook letters -> NED letters
                    lengths.append(segs)
    return WordSet.from_unit(words, lengths, radius_m)


def leg_candidates(start: ArrayLike, goal: ArrayLike, limits: TurnLimits, reverse: bool = True) -> WordSet:
    """Every candidate the planner weighs between pose pairs.

    Forwards only (``reverse=False`` or no reversing in the limits): the six Dubins words at
    the forward radius. With reversing: those, the four words that back along a straight
    between two forward arcs (:func:`kbctrl.plan.dubins.backing_straight_candidates`), and,
    where the limits allow backing turns (``reverse_arcs``), the six Dubins words swum
    backwards at the reverse radius and the 48 Reeds-Shepp words at the radius serving both
    directions.
    """
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    words = dubins_candidates(s, g, limits.r_forward_m)
    if reverse and limits.can_reverse:
        words = words + backing_straight_candidates(s, g, limits.r_forward_m)
        if limits.reverse_arcs:
            words = words + reverse_dubins_candidates(s, g, limits.r_reverse_m) \
                + reeds_shepp_candidates(s, g, limits.r_both_m)
    return words


def fastest_legs(start: ArrayLike, goal: ArrayLike, limits: TurnLimits, reverse: bool = True, *,
                 cusp_s: float = 0.0, by_ends: bool = False) -> Fastest:
    """The fastest candidate (:func:`leg_candidates`) for each pose pair, each checked to end on its goal.

    ``cusp_s`` and ``by_ends`` as in :func:`kbctrl.plan.words.fastest`.
    """
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    rev = limits.v_reverse_m_s if reverse else 0.0
    return fastest(s, g, leg_candidates(s, g, limits, reverse), limits.v_forward_m_s, rev, cusp_s, by_ends)


def reeds_shepp_path(start: ArrayLike, goal: ArrayLike, limits: TurnLimits) -> Path:
    """The fastest path from one pose to another, forwards and backwards (see the module's notes).

    Parameters
    ----------
    start, goal : (3,) array_like
        Poses (x_m, y_m, psi_rad).
    limits : TurnLimits
        Radii and speeds; without reversing in them this is the Dubins path.

    Returns
    -------
    Path
    """
    best = fastest_legs(start, goal, limits)
    return Path.from_word(as_poses(start)[0], str(best.word[0]), best.lengths_m[0], float(best.radius_m[0]), limits)


def shortest_reeds_shepp_m(start: ArrayLike, goal: ArrayLike, radius_m: float) -> np.ndarray:
    """Length (m) of the shortest Reeds-Shepp path for each pose pair ((N,) array), one radius both ways."""
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    return fastest(s, g, reeds_shepp_candidates(s, g, radius_m), 1.0, 1.0).time_s
