"""Dubins paths: the shortest forward path between two poses with a minimum turning radius.

The six words LSL, RSR, LSR, RSL, RLR, LRL in closed form (Shkel and Lumelsky, "Classification
of the Dubins set", Robotics and Autonomous Systems 34, 2001), vectorised over pose pairs.

The frame. The textbooks write the formulas in the mathematicians' frame, x' = cos(theta),
y' = sin(theta), theta' = +1/R on a left (anticlockwise) turn. The NED equations of
:mod:`kbctrl.plan.words` are the same equations symbol for symbol, x' = cos(psi),
y' = sin(psi), psi' = +1/R, but there +1 is a turn to starboard (clockwise seen from above).
So the formulas are used on the NED numbers as they stand, and only the letters change: the
textbook's L is our R. :func:`_ned` makes that one exchange, at the boundary.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from kbctrl.plan.path import Path
from kbctrl.plan.turning import TurnLimits
from kbctrl.plan.words import WordSet, as_poses, fastest, swap_sides

TWO_PI = 2.0 * math.pi
ROUND = 1e-10  # rounding allowed in a word's existence test; the end-pose check has the last word


def _mod2pi(a: np.ndarray) -> np.ndarray:
    return np.mod(a, TWO_PI)


def _ned(textbook_word: str) -> str:
    """The NED word of a textbook (anticlockwise = L) word: L and R exchanged."""
    return swap_sides(textbook_word)


def dubins_candidates(start: ArrayLike, goal: ArrayLike, radius_m: float) -> WordSet:
    """The six Dubins words between pose pairs, lengths in m (NaN where a word has no solution).

    Parameters
    ----------
    start, goal : (3,) or (N, 3) array_like
        Poses (x_m, y_m, psi_rad).
    radius_m : float
        Turning radius (m).

    Returns
    -------
    WordSet
        Forward segments only.
    """
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    dx, dy = g[:, 0] - s[:, 0], g[:, 1] - s[:, 1]
    D = np.hypot(dx, dy)
    d = D / radius_m
    # Coincident positions: any reference direction will do; the start heading keeps a
    # zero-length word exact.
    phi = np.where(D > 1e-12, np.arctan2(dy, dx), s[:, 2])
    a, b = _mod2pi(s[:, 2] - phi), _mod2pi(g[:, 2] - phi)
    sa, sb, ca, cb, cab = np.sin(a), np.sin(b), np.cos(a), np.cos(b), np.cos(a - b)
    nan = np.nan
    with np.errstate(invalid="ignore"):
        # Textbook LSL
        p2 = 2.0 + d ** 2 - 2.0 * cab + 2.0 * d * (sa - sb)
        tmp = np.arctan2(cb - ca, d + sa - sb)
        lsl = [_mod2pi(tmp - a), np.sqrt(np.clip(p2, 0.0, None)), _mod2pi(b - tmp)]
        lsl_ok = p2 >= -ROUND
        # Textbook RSR
        p2 = 2.0 + d ** 2 - 2.0 * cab + 2.0 * d * (sb - sa)
        tmp = np.arctan2(ca - cb, d - sa + sb)
        rsr = [_mod2pi(a - tmp), np.sqrt(np.clip(p2, 0.0, None)), _mod2pi(tmp - b)]
        rsr_ok = p2 >= -ROUND
        # Textbook LSR
        p2 = -2.0 + d ** 2 + 2.0 * cab + 2.0 * d * (sa + sb)
        p = np.sqrt(np.clip(p2, 0.0, None))
        tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        lsr = [_mod2pi(tmp - a), p, _mod2pi(tmp - b)]
        lsr_ok = p2 >= -ROUND
        # Textbook RSL
        p2 = -2.0 + d ** 2 + 2.0 * cab - 2.0 * d * (sa + sb)
        p = np.sqrt(np.clip(p2, 0.0, None))
        tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        rsl = [_mod2pi(a - tmp), p, _mod2pi(b - tmp)]
        rsl_ok = p2 >= -ROUND
        # Textbook RLR: the middle arc is the long one (> pi), as on a shortest path
        c = (6.0 - d ** 2 + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0
        tmp = np.arctan2(ca - cb, d - sa + sb)
        p = _mod2pi(TWO_PI - np.arccos(np.clip(c, -1.0, 1.0)))
        t = _mod2pi(a - tmp + _mod2pi(p / 2.0))
        rlr = [t, p, _mod2pi(a - b - t + _mod2pi(p))]
        rlr_ok = np.abs(c) <= 1.0 + ROUND
        # Textbook LRL
        c = (6.0 - d ** 2 + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0
        tmp = np.arctan2(ca - cb, d + sa - sb)
        p = _mod2pi(TWO_PI - np.arccos(np.clip(c, -1.0, 1.0)))
        t = _mod2pi(-a - tmp + p / 2.0)
        lrl = [t, p, _mod2pi(_mod2pi(b) - a - t + _mod2pi(p))]
        lrl_ok = np.abs(c) <= 1.0 + ROUND
    words, lengths = [], []
    for tw, lw, ok in (("LSL", lsl, lsl_ok), ("RSR", rsr, rsr_ok), ("LSR", lsr, lsr_ok), ("RSL", rsl, rsl_ok),
                       ("RLR", rlr, rlr_ok), ("LRL", lrl, lrl_ok)):
        arr = np.stack(lw, axis=-1)
        arr[~ok] = nan
        words.append(_ned(tw))
        lengths.append(arr)
    return WordSet.from_unit(words, lengths, radius_m)


def reverse_dubins_candidates(start: ArrayLike, goal: ArrayLike, radius_m: float) -> WordSet:
    """The six Dubins words swum wholly backwards (lengths negative, in m).

    Backing with heading psi moves like a forward vessel with heading psi + pi, whose
    starboard is the real vessel's port: the Dubins words of the turned-round poses, with L
    and R exchanged and the lengths negated.
    """
    s, g = as_poses(start).copy(), as_poses(goal).copy()
    s[:, 2] += math.pi
    g[:, 2] += math.pi
    fwd = dubins_candidates(s, g, radius_m)
    return WordSet(tuple(swap_sides(w) for w in fwd.words), -fwd.lengths_m, fwd.radius_m)


def backing_straight_candidates(start: ArrayLike, goal: ArrayLike, radius_m: float) -> WordSet:
    """The four words arc forwards, straight backwards, arc forwards (LSL, RSR, LSR, RSL; m).

    For a vessel that can back along a line but cannot be steered along a backing arc (the
    coupled fidelity, whose backing turn an unstable yaw mode decides), a cusp is only worth
    having on a straight: forwards round a circle onto a line, back along it, forwards round
    a second circle onto the goal. Worked in the NED frame itself (no letter exchange). With
    turn signs k1, k2 (+1 starboard) the circles' centres are ``c = p + R k n(psi)``, ``n``
    the starboard unit vector. On the line the heading is ``h``, the vessel backs by ``l``,
    and ``c2 - c1 = -l h + R (k2 - k1) n(h)``: in the frame of ``h`` the centres' offset has
    the components ``(-l, R (k2 - k1))``, which gives ``l`` and the line's heading in closed
    form (an inner tangent, k1 != k2, needs the circles 2R apart). Each arc is the forward
    turn of its sign onto or off that heading, in [0, 2 pi) radii.

    Parameters
    ----------
    start, goal : (3,) or (N, 3) array_like
        Poses (x_m, y_m, psi_rad).
    radius_m : float
        Turning radius of the forward arcs (m).

    Returns
    -------
    WordSet
        Lengths (arc, -straight, arc) in m, NaN where a word has no solution.
    """
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    R = float(radius_m)
    words, lengths = [], []
    for w1, k1 in (("L", -1.0), ("R", 1.0)):
        c1 = s[:, :2] + R * k1 * np.c_[-np.sin(s[:, 2]), np.cos(s[:, 2])]
        for w2, k2 in (("L", -1.0), ("R", 1.0)):
            c2 = g[:, :2] + R * k2 * np.c_[-np.sin(g[:, 2]), np.cos(g[:, 2])]
            d = c2 - c1
            D2 = d[:, 0] ** 2 + d[:, 1] ** 2
            b = R * (k2 - k1)
            ok = D2 >= b * b - ROUND
            line = np.sqrt(np.clip(D2 - b * b, 0.0, None))
            h = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(b, -line)
            arcs = [_mod2pi(k1 * (h - s[:, 2])), _mod2pi(k2 * (g[:, 2] - h))]
            # A turn of a rounding error is no turn (not a full circle).
            arcs = [np.where(a > TWO_PI - 1e-9, 0.0, a) for a in arcs]
            arr = np.stack([arcs[0], -line / R, arcs[1]], axis=-1)
            arr[~ok] = np.nan
            words.append(w1 + "S" + w2)
            lengths.append(arr)
    return WordSet.from_unit(words, lengths, R)


def dubins_length_m(start: ArrayLike, goal: ArrayLike, radius_m: float) -> np.ndarray:
    """Length (m) of the shortest forward path for each pose pair ((N,) array)."""
    s, g = np.broadcast_arrays(as_poses(start), as_poses(goal))
    return fastest(s, g, dubins_candidates(s, g, radius_m), 1.0, 0.0).time_s


def dubins_path(start: ArrayLike, goal: ArrayLike, limits: TurnLimits, radius_m: float | None = None) -> Path:
    """The shortest forward path from one pose to another.

    Parameters
    ----------
    start, goal : (3,) array_like
        Poses (x_m, y_m, psi_rad).
    limits : TurnLimits
        Its forward radius is the turning radius, and its speeds give the path's time.
    radius_m : float, optional
        A radius to use instead (m), for instance a wider one.

    Returns
    -------
    Path
    """
    r = limits.r_forward_m if radius_m is None else float(radius_m)
    s, g = as_poses(start), as_poses(goal)
    best = fastest(s, g, dubins_candidates(s, g, r), 1.0, 0.0)
    return Path.from_word(s[0], str(best.word[0]), best.lengths_m[0], r, limits)
