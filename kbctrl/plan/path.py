"""A planned path: segments of arcs and straights, forwards or backwards, and its samples for tracking.

Conventions (NED, as the model): x north, y east, psi the vessel's heading from north
towards east. A segment's kind says where its arc's centre lies, seen from the vessel:
``R`` to starboard, ``L`` to port, ``S`` a straight. Its direction is +1 swimming forwards
(the course over ground is the heading) or -1 backwards with the reversed wave (the course
is the heading + pi). Along a signed length l (+ forwards, - backwards) the heading changes
by ``k l / R`` with k = +1 for R, -1 for L, so an R arc forwards turns the vessel to
starboard and an R arc backwards turns its heading to port while it backs round the same
centre. A cusp is where the direction changes: the vessel stops and reverses its wave;
its position and heading are continuous there, its course jumps by pi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import ArrayLike

from kbctrl.errors import UserError
from kbctrl.io import write_csv
from kbctrl.model.geometry import ssa
from kbctrl.plan.turning import TurnLimits
from kbctrl.plan.words import KAPPA, ZERO_LENGTH_M, advance

JOIN_TOL = 1e-6
"""Largest gap (m, rad) between one path's end and the next one's start in :meth:`Path.concat`."""


@dataclass(frozen=True)
class Segment:
    """One arc or straight of a path.

    Attributes
    ----------
    kind : {"L", "S", "R"}
        Turn to port (centre on the port side), straight, turn to starboard.
    length_m : float
        Length travelled (m, >= 0).
    direction : {1, -1}
        Forwards or backwards (the reversed wave).
    radius_m : float
        The arc's radius (m); ``inf`` for a straight.
    """

    kind: str
    length_m: float
    direction: int = 1
    radius_m: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in KAPPA:
            raise UserError(f"segment: kind must be 'L', 'S' or 'R', got {self.kind!r}")
        if self.direction not in (1, -1):
            raise UserError(f"segment: direction must be +1 or -1, got {self.direction!r}")
        if not (0.0 <= self.length_m < math.inf):
            raise UserError(f"segment: length must be finite and not negative, got {self.length_m!r}")
        if self.kind == "S":
            object.__setattr__(self, "radius_m", math.inf)
        elif not (0.0 < self.radius_m < math.inf):
            raise UserError(f"segment: an arc needs a positive finite radius, got {self.radius_m!r}")

    @property
    def kappa(self) -> int:
        """-1, 0 or +1 for L, S, R."""
        return KAPPA[self.kind]

    @property
    def signed_length_m(self) -> float:
        """Length times direction (m)."""
        return self.direction * self.length_m

    @property
    def curvature_1_m(self) -> float:
        """Signed curvature of the travelled curve (1/m): + where the course turns to starboard."""
        return self.direction * self.kappa / self.radius_m

    @property
    def heading_change_rad(self) -> float:
        """Change of the vessel's heading along the segment (rad)."""
        return self.kappa * self.signed_length_m / self.radius_m


@dataclass(frozen=True)
class PathSamples:
    """A path sampled along its length, for tracking.

    Points lie at most ``ds_m`` apart and include every segment's ends exactly. At a cusp
    the point appears twice: once ending the leg that arrives (its direction, course and
    curvature) and once starting the next leg; ``s_m`` repeats there and increases strictly
    within a leg. A junction sample that is no cusp carries the segment ending there (the
    first sample the first segment).

    Attributes
    ----------
    s_m : (n,) ndarray
        Distance travelled from the start (m).
    t_s : (n,) ndarray
        Planned time from the start (s), at the limits' speeds.
    x_m, y_m : (n,) ndarray
        Position, north and east (m).
    heading_rad : (n,) ndarray
        The vessel's heading psi, not wrapped: continuous along the path, cusps included.
    course_rad : (n,) ndarray
        Direction of travel over ground: the heading, + pi while backing; not wrapped.
    direction : (n,) ndarray of int
        +1 forwards, -1 backwards.
    curvature_1_m : (n,) ndarray
        Signed curvature of the travelled curve (1/m), + where the course turns to starboard.
    leg : (n,) ndarray of int
        0 from the start, one more after every cusp.
    """

    s_m: np.ndarray
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    course_rad: np.ndarray
    direction: np.ndarray
    curvature_1_m: np.ndarray
    leg: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The samples as named columns (units in the names)."""
        return {"s_m": self.s_m, "t_s": self.t_s, "x_m": self.x_m, "y_m": self.y_m,
                "heading_rad": self.heading_rad, "course_rad": self.course_rad, "direction": self.direction,
                "curvature_1_m": self.curvature_1_m, "leg": self.leg}

    def to_csv(self, path: str | FilePath) -> FilePath:
        """Write the columns as CSV; returns the path."""
        return write_csv(path, self.columns())


@dataclass(frozen=True)
class Path:
    """A start pose and segments, with the turning limits they were planned for.

    Attributes
    ----------
    start : tuple of float
        (x_m, y_m, psi_rad).
    segments : tuple of Segment
    limits : TurnLimits
        Speeds for the times, and the radii the plan respects.
    """

    start: tuple[float, float, float]
    segments: tuple[Segment, ...]
    limits: TurnLimits

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))
        object.__setattr__(self, "segments", tuple(self.segments))
        if len(self.start) != 3 or not all(math.isfinite(v) for v in self.start):
            raise UserError(f"path: the start pose must be three finite numbers (x, y, psi), got {self.start}")

    @staticmethod
    def from_word(start: ArrayLike, word: str, lengths_m: ArrayLike, radius_m: float, limits: TurnLimits) -> Path:
        """A path from a word and its signed lengths (m); segments shorter than 1e-9 m are dropped."""
        segs = tuple(Segment(k, abs(float(v)), 1 if v > 0 else -1, radius_m)
                     for k, v in zip(word, np.asarray(lengths_m, dtype=float)) if abs(v) > ZERO_LENGTH_M)
        x, y, psi = np.asarray(start, dtype=float).ravel()
        return Path((x, y, psi), segs, limits)

    @cached_property
    def _ends(self) -> np.ndarray:
        """(n_segments + 1, 3) poses at the segments' ends, the start first; heading not wrapped."""
        poses = [np.asarray(self.start)]
        for seg in self.segments:
            x0, y0, psi0 = poses[-1]
            x, y, psi = advance(x0, y0, psi0, seg.kappa, seg.signed_length_m, seg.radius_m)
            poses.append(np.array([float(x), float(y), float(psi)]))
        return np.array(poses)

    @cached_property
    def _s_ends(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum([seg.length_m for seg in self.segments])])

    @property
    def end(self) -> tuple[float, float, float]:
        """The pose at the end (x_m, y_m, psi_rad), psi wrapped to [-pi, pi)."""
        x, y, psi = self._ends[-1]
        return float(x), float(y), ssa(float(psi))

    @property
    def length_m(self) -> float:
        """Distance travelled (m), forwards and backwards."""
        return float(self._s_ends[-1])

    @property
    def reverse_length_m(self) -> float:
        """Distance travelled backwards (m)."""
        return float(sum(seg.length_m for seg in self.segments if seg.direction < 0))

    @property
    def forward_length_m(self) -> float:
        """Distance travelled forwards (m)."""
        return self.length_m - self.reverse_length_m

    @property
    def n_cusps(self) -> int:
        """How often the direction changes."""
        dirs = [seg.direction for seg in self.segments]
        return int(sum(a != b for a, b in zip(dirs, dirs[1:])))

    @property
    def time_s(self) -> float:
        """Time at the limits' speeds through the water (s); ``inf`` for backing where reversing is unavailable."""
        return self._time(self.limits.v_forward_m_s, self.limits.v_reverse_m_s)

    def time_bounds_s(self) -> tuple[float, float]:
        """The time (s) at ground speeds v + c and v - c, c the current the limits were widened for.

        Bounds for a uniform current: the ground speed along the path lies between them
        whatever the current's direction. Equal to :attr:`time_s` twice in still water.
        """
        lim, c = self.limits, self.limits.current_m_s
        v_rev_slow = lim.v_reverse_m_s - c if lim.can_reverse else 0.0
        return (self._time(lim.v_forward_m_s + c, lim.v_reverse_m_s + c if lim.can_reverse else 0.0),
                self._time(lim.v_forward_m_s - c, max(v_rev_slow, 0.0)))

    def _time(self, v_forward: float, v_reverse: float) -> float:
        rev = self.reverse_length_m
        t_rev = 0.0 if rev == 0.0 else (rev / v_reverse if v_reverse > 0.0 else math.inf)
        return self.forward_length_m / v_forward + t_rev

    @property
    def radius_m(self) -> float:
        """The smallest arc radius on the path (m); ``inf`` for straights only."""
        return min((seg.radius_m for seg in self.segments), default=math.inf)

    @property
    def word(self) -> str:
        """The segments as letters, each followed by + (forwards) or - (backwards), e.g. ``"R+S+L-"``."""
        return "".join(seg.kind + ("+" if seg.direction > 0 else "-") for seg in self.segments)

    def pose_at(self, s_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose after travelling ``s_m`` (clipped to [0, length]).

        Parameters
        ----------
        s_m : array_like
            Distance travelled (m), any shape.

        Returns
        -------
        x_m, y_m, psi_rad : ndarray
            Arrays of the shape of ``s_m``; psi not wrapped (continuous along the path).
        """
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        if not self.segments:
            x0, y0, p0 = self.start
            return np.full(s.shape, x0), np.full(s.shape, y0), np.full(s.shape, p0)
        i = np.clip(np.searchsorted(self._s_ends, s, side="right") - 1, 0, len(self.segments) - 1)
        kappa = np.array([seg.kappa for seg in self.segments])[i]
        direction = np.array([seg.direction for seg in self.segments])[i]
        radius = np.array([seg.radius_m for seg in self.segments])[i]
        p0 = self._ends[i]
        return advance(p0[..., 0], p0[..., 1], p0[..., 2], kappa, direction * (s - self._s_ends[i]), radius)

    def sample(self, ds_m: float) -> PathSamples:
        """Points along the path at most ``ds_m`` apart, segment ends and cusps exact (see :class:`PathSamples`)."""
        if not ds_m > 0.0:
            raise UserError(f"path: the sample spacing must be positive, got {ds_m!r}")
        s_parts, seg_parts = [], []
        prev_dir = None
        for i, seg in enumerate(self.segments):
            if seg.length_m == 0.0:
                continue
            n = max(1, math.ceil(seg.length_m / ds_m - 1e-9))
            local = np.linspace(0.0, seg.length_m, n + 1)
            if prev_dir == seg.direction:
                local = local[1:]  # the junction ends the previous segment
            s_parts.append(self._s_ends[i] + local)
            seg_parts.append(np.full(local.shape, i))
            prev_dir = seg.direction
        if not s_parts:
            x0, y0, p0 = self.start
            one = np.zeros(1)
            return PathSamples(one, one.copy(), one + x0, one + y0, one + p0, one + p0, np.ones(1, int), one.copy(),
                               np.zeros(1, int))
        s = np.concatenate(s_parts)
        idx = np.concatenate(seg_parts)
        kappa = np.array([seg.kappa for seg in self.segments])[idx]
        direction = np.array([seg.direction for seg in self.segments])[idx]
        radius = np.array([seg.radius_m for seg in self.segments])[idx]
        p0 = self._ends[idx]
        x, y, psi = advance(p0[:, 0], p0[:, 1], p0[:, 2], kappa, direction * (s - self._s_ends[idx]), radius)
        leg = np.concatenate([[0], np.cumsum(direction[1:] != direction[:-1])])
        lim = self.limits
        speed = np.where(direction > 0, lim.v_forward_m_s, lim.v_reverse_m_s)
        with np.errstate(divide="ignore"):
            dt = np.diff(s) / speed[1:]
        t = np.concatenate([[0.0], np.cumsum(np.where(np.diff(s) > 0, dt, 0.0))])
        return PathSamples(s, t, x, y, psi, psi + np.where(direction < 0, math.pi, 0.0), direction.astype(int),
                           direction * kappa / radius, leg.astype(int))

    @staticmethod
    def concat(paths: list[Path]) -> Path:
        """One path from paths that follow on from each other (each starts where the previous ends).

        Raises
        ------
        UserError
            For no paths, a gap above 1e-6 m or rad between two, or different limits.
        """
        if not paths:
            raise UserError("path: nothing to concatenate")
        for a, b in zip(paths, paths[1:]):
            ax, ay, apsi = a.end
            gap = max(math.hypot(b.start[0] - ax, b.start[1] - ay), abs(ssa(b.start[2] - apsi)))
            if gap > JOIN_TOL:
                raise UserError(f"path: a path starts {gap:.3g} m or rad away from the end of the one before")
            if b.limits != a.limits:
                raise UserError("path: paths planned for different turn limits cannot be joined")
        return Path(paths[0].start, tuple(seg for p in paths for seg in p.segments), paths[0].limits)

    def to_json(self) -> dict:
        """Start, segments and totals as a small dict."""
        return {"start": list(self.start), "word": self.word,
                "segments": [{"kind": s.kind, "length_m": s.length_m, "direction": s.direction,
                              "radius_m": s.radius_m if math.isfinite(s.radius_m) else None}
                             for s in self.segments],
                "length_m": self.length_m, "reverse_length_m": self.reverse_length_m, "time_s": self.time_s,
                "n_cusps": self.n_cusps}
