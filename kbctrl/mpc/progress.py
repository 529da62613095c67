"""Waypoint progress: when a waypoint counts as reached, and when it was missed.

Two rules, applied to the straight stretch between two successive positions (so
that a vessel sampled every 0.4 s cannot step over an acceptance circle
between samples):

* ``circle`` (default): the waypoint counts when the stretch enters its
  acceptance circle;
* ``gate``: it counts when the stretch crosses the waypoint's gate, the
  segment through the waypoint perpendicular to the direction it is to be
  passed in, out to the acceptance radius on either side. A vessel that passes
  0.3 m abeam of a waypoint with a 0.25 m radius has missed it under both
  rules; one that passes 0.2 m abeam has reached it under both, but under the
  gate rule it counts only once it is level with the waypoint.

The same :class:`WaypointProgress` serves the controller (on the positions it
measures or estimates) and the judge of a run (on the plant's true positions,
every 0.01 s), so the two agree whenever the controller sees the truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

RULES = ("circle", "gate")


def _circle_entry(p: tuple[float, float], q: tuple[float, float], c: tuple[float, float],
                  radius: float) -> float | None:
    """The fraction of the way from p to q at which the stretch first comes within ``radius`` of c.

    Points as plain (north, east) floats: called every sample, where numpy's per-call cost on
    two-vectors would be most of the time."""
    dx, dy = q[0] - p[0], q[1] - p[1]
    fx, fy = p[0] - c[0], p[1] - c[1]
    ff, r2 = fx * fx + fy * fy, radius * radius
    if ff <= r2:
        return 0.0
    a = dx * dx + dy * dy
    if a == 0.0:
        return None
    b = 2.0 * (fx * dx + fy * dy)
    disc = b * b - 4.0 * a * (ff - r2)
    if disc < 0.0:
        return None
    lam = (-b - math.sqrt(disc)) / (2.0 * a)
    return lam if 0.0 <= lam <= 1.0 else None


def _gate_crossing(p: tuple[float, float], q: tuple[float, float], c: tuple[float, float],
                   along: tuple[float, float], radius: float) -> float | None:
    """The fraction of the way from p to q at which the stretch crosses the gate at c (normal ``along``)."""
    sp = (p[0] - c[0]) * along[0] + (p[1] - c[1]) * along[1]
    sq = (q[0] - c[0]) * along[0] + (q[1] - c[1]) * along[1]
    if sp > 0.0 or sq < 0.0 or sp == sq:   # crossed only from behind the gate to beyond it
        return None
    lam = sp / (sp - sq)
    x = p[0] + lam * (q[0] - p[0]) - c[0]
    y = p[1] + lam * (q[1] - p[1]) - c[1]
    return lam if math.hypot(x, y) <= radius else None


@dataclass
class WaypointProgress:
    """The active waypoint, and when each was reached, by the ``circle`` or the ``gate`` rule.

    Parameters
    ----------
    waypoints_m : (n, 2) array
        North, east in m.
    radii_m : (n,) array
        Acceptance radii in m.
    rule : {"circle", "gate"}
    gate_directions : (n, 2) array, optional
        For the gate rule: the unit direction each waypoint is to be passed in
        (default: from the previous waypoint, or the start, towards it).
    start_m : (2,) array, optional
        The start position, for the default gate direction of the first waypoint.
    """

    waypoints_m: np.ndarray
    radii_m: np.ndarray
    rule: str = "circle"
    gate_directions: np.ndarray | None = None
    start_m: np.ndarray | None = None
    active: int = 0
    reached_at_s: list[float] = field(default_factory=list)
    margin_m: float = 0.0
    """Count a waypoint only this far inside its radius (at most half the radius): a controller
    steering on an estimate sets it from the estimate's position uncertainty."""
    final_gate: bool = False
    """With a margin, the last waypoint counts under the gate rule whatever ``rule`` says: where the
    estimate passes level with it, nearest its centre, not where it first enters the circle. The
    run ends at the last waypoint, so there a count the true position does not share is never
    made good by the path swum on (at an earlier one the path goes on through the centre)."""

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"unknown waypoint rule {self.rule!r}: expected one of {', '.join(RULES)}")
        if self.gate_directions is None:
            start = np.zeros(2) if self.start_m is None else np.asarray(self.start_m, dtype=float)
            pts = np.vstack([start, self.waypoints_m])
            d = np.diff(pts, axis=0)
            self.gate_directions = d / np.linalg.norm(d, axis=1, keepdims=True)

    @property
    def n(self) -> int:
        return len(self.waypoints_m)

    @property
    def finished(self) -> bool:
        return self.active >= self.n

    def counted_radius(self, i: int) -> float:
        """The circle waypoint i counts in: its acceptance radius less the estimate's margin (at most half)."""
        r = float(self.radii_m[i])
        return r - min(self.margin_m, 0.5 * r)

    def set_gate_direction(self, i: int, course_rad: float) -> None:
        """Pass waypoint i in this direction over ground (e.g. the planned path's there)."""
        assert self.gate_directions is not None
        self.gate_directions[i] = (np.cos(course_rad), np.sin(course_rad))

    def update(self, t0: float, p0, t1: float, p1) -> int:
        """Advance over the straight stretch from p0 (at t0) to p1 (at t1); returns how many waypoints it reached."""
        p = (float(p0[0]), float(p0[1]))
        q = (float(p1[0]), float(p1[1]))
        count, lam0 = 0, 0.0
        while not self.finished:
            i = self.active
            c = (float(self.waypoints_m[i, 0]), float(self.waypoints_m[i, 1]))
            start = (p[0] + lam0 * (q[0] - p[0]), p[1] + lam0 * (q[1] - p[1]))
            radius = self.counted_radius(i)
            at_gate = self.final_gate and self.margin_m > 0.0 and i == self.n - 1
            if self.rule == "circle" and not at_gate:
                lam = _circle_entry(start, q, c, radius)
            else:
                assert self.gate_directions is not None
                g = self.gate_directions[i]
                lam = _gate_crossing(start, q, c, (float(g[0]), float(g[1])), radius)
            if lam is None:
                break
            lam0 = lam0 + lam * (1.0 - lam0)
            self.reached_at_s.append(float(t0 + lam0 * (t1 - t0)))
            self.active += 1
            count += 1
        return count

    def update_path(self, t_s: np.ndarray, xy: np.ndarray) -> None:
        """Advance along a sampled path (times (k,), positions (k, 2)), stretch by stretch."""
        for k in range(1, len(t_s)):
            if self.finished:
                break
            self.update(t_s[k - 1], xy[k - 1], t_s[k], xy[k])


class FollowsProgress:
    """What a holder of a :class:`WaypointProgress` (``self.progress``) shows of it: the guidances and the MPC."""

    progress: WaypointProgress

    @property
    def active(self) -> int:
        """The waypoint being steered for (the course's length once finished)."""
        return self.progress.active

    @property
    def finished(self) -> bool:
        return self.progress.finished

    @property
    def reached_at_s(self) -> list[float]:
        return self.progress.reached_at_s
