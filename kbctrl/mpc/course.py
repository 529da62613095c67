"""Courses: a start pose and waypoints, read from YAML and checked once.

File format (metres in the NED frame, x north, y east)::

    name: square            # optional
    start: {x: 0.0, y: 0.0, psi_deg: 0.0}
    acceptance_radius: 0.5  # m, default for every waypoint
    waypoints:
      - [6.0, 0.0]
      - {x: 6.0, y: 6.0, radius: 0.8}

A mistake (missing key, non-numeric or non-finite value, no waypoints, two
consecutive identical waypoints, a negative radius, an unknown key) raises
:class:`~kbctrl.errors.ConfigError` naming the file and the entry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kbctrl.errors import ConfigError
from kbctrl.model.config import check_keys, number, read_yaml
from kbctrl.model.geometry import cross_track
from kbctrl.resources import resolve_named


@dataclass(frozen=True)
class Course:
    """A start pose and waypoints; ``radii_m[i]`` is waypoint i's acceptance radius."""

    name: str
    start_xy_m: tuple[float, float]
    start_psi_rad: float
    waypoints_m: np.ndarray   # (n, 2): north, east
    radii_m: np.ndarray       # (n,)

    @classmethod
    def from_waypoints(cls, waypoints, start=(0.0, 0.0), start_psi_deg: float = 0.0,
                       acceptance_radius_m: float | list[float] = 0.5, name: str = "course") -> Course:
        """A course from waypoints in code, checked as a course file is.

        Parameters
        ----------
        waypoints : sequence of (north, east)
            Waypoints in m, NED.
        start : (north, east)
            The start position in m.
        start_psi_deg : float
            The start heading in deg (0 = north, 90 = east).
        acceptance_radius_m : float or list of float
            Each waypoint's acceptance radius in m (one for all, or one each).
        name : str
        """
        pts = [[float(v) for v in wp] for wp in waypoints]
        radii = acceptance_radius_m if isinstance(acceptance_radius_m, list) else [acceptance_radius_m] * len(pts)
        if len(radii) != len(pts):
            raise ConfigError(f"{name}: {len(radii)} acceptance radii for {len(pts)} waypoints")
        data = {"name": name, "start": {"x": float(start[0]), "y": float(start[1]), "psi_deg": float(start_psi_deg)},
                "waypoints": [{"x": p[0], "y": p[1], "radius": float(r)} if len(p) == 2 else p
                              for p, r in zip(pts, radii)]}
        return course_from_dict(data, name, default_name=name)

    @property
    def n(self) -> int:
        return len(self.waypoints_m)

    def with_acceptance_radius(self, radius_m: float) -> Course:
        """The same course with every waypoint's acceptance radius ``radius_m`` (m)."""
        return replace(self, radii_m=np.full(self.n, float(radius_m)))

    def polyline(self) -> np.ndarray:
        """The start followed by the waypoints, (n + 1, 2)."""
        return np.vstack([self.start_xy_m, self.waypoints_m])

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.polyline(), axis=0), axis=1)))

    def segment(self, i: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Segment leading to waypoint i: its start point, unit direction and length."""
        pts = self.polyline()
        d = pts[i + 1] - pts[i]
        length = float(np.linalg.norm(d))
        return pts[i], d / length, length

    def cross_track_m(self, i: int, xy: np.ndarray) -> np.ndarray:
        """Signed distance of points from the line of the segment leading to waypoint i (+ to its right)."""
        p0, t, _ = self.segment(i)
        xy = np.atleast_2d(xy)
        return cross_track(p0[0], p0[1], t[0], t[1], xy[:, 0], xy[:, 1])


def course_from_dict(data: dict, where: str, default_name: str = "course") -> Course:
    check_keys(data, where, required=("start", "waypoints"), optional=("name", "acceptance_radius", "description"))
    start = data["start"]
    if not isinstance(start, dict):
        raise ConfigError(f"{where}: 'start' must be a mapping with x, y, psi_deg, got {start!r}")
    check_keys(start, f"{where}: start", required=("x", "y", "psi_deg"))
    sx = number(start["x"], f"{where}: start.x")
    sy = number(start["y"], f"{where}: start.y")
    psi = math.radians(number(start["psi_deg"], f"{where}: start.psi_deg"))
    default_r = number(data.get("acceptance_radius", 0.5), f"{where}: acceptance_radius", positive=True)
    wps = data["waypoints"]
    if not isinstance(wps, list) or not wps:
        raise ConfigError(f"{where}: 'waypoints' must be a non-empty list, got {wps!r}")
    pts: list[tuple[float, float]] = []
    radii: list[float] = []
    for i, wp in enumerate(wps):
        at = f"{where}: waypoints[{i}]"
        if isinstance(wp, list):
            if len(wp) != 2:
                raise ConfigError(f"{at}: expected [x, y], got {wp!r}")
            x, y, r = number(wp[0], f"{at} x"), number(wp[1], f"{at} y"), default_r
        elif isinstance(wp, dict):
            check_keys(wp, at, required=("x", "y"), optional=("radius",))
            x, y = number(wp["x"], f"{at}.x"), number(wp["y"], f"{at}.y")
            r = number(wp.get("radius", default_r), f"{at}.radius", positive=True)
        else:
            raise ConfigError(f"{at}: expected [x, y] or a mapping with x, y and optional radius, got {wp!r}")
        prev = pts[-1] if pts else (sx, sy)
        if (x, y) == tuple(prev):
            what = f"waypoints[{i - 1}]" if pts else "the start"
            raise ConfigError(f"{at}: ({x:g}, {y:g}) repeats {what}; consecutive waypoints must differ")
        pts.append((x, y))
        radii.append(r)
    name = str(data.get("name", default_name))
    return Course(name, (sx, sy), psi, np.asarray(pts, dtype=float), np.asarray(radii, dtype=float))


def load_course(path: str | Path) -> Course:
    """Read and check a course.

    Parameters
    ----------
    path : path
        A course file (``start: {x, y, psi_deg}``, ``acceptance_radius``, ``waypoints``), or a
        shipped course by name (``square``, ``tank_square``, ...: :func:`kbctrl.resources.shipped_names`).

    Returns
    -------
    Course
    """
    path = resolve_named(path, "course")
    return course_from_dict(read_yaml(path), str(path), default_name=path.stem)
