"""Simulated time on both ends of a link: K times the wall clock, from a common convention.

The topside and the simulated robot each keep a :class:`Clock` with the same time scale
K: simulated seconds are K times the wall-clock seconds since the clock started. Times
on the wire are the robot's; the topside relates them to its own clock through the
messages it receives, never by assuming that the two clocks started together.
"""
from __future__ import annotations

import math
import time

from kbctrl.errors import UserError


def check_time_scale(k: float, option: str = "--time-scale") -> float:
    """``k`` if it is a positive finite number, else a one-line :class:`UserError`."""
    if not (math.isfinite(k) and k > 0):
        raise UserError(f"{option} must be a positive number (simulated seconds per wall-clock second), got {k:g}")
    return float(k)


class Clock:
    """Simulated time ``now()`` = K x (wall-clock seconds since the clock started).

    Parameters
    ----------
    time_scale : float
        K: 1 is real time, 20 runs twenty times faster.
    """

    def __init__(self, time_scale: float = 1.0):
        self.time_scale = check_time_scale(time_scale, "time_scale")
        self._w0 = time.monotonic()

    def now(self) -> float:
        """Simulated seconds since the start."""
        return (time.monotonic() - self._w0) * self.time_scale

    def wall_s(self, sim_s: float) -> float:
        """The wall-clock length of ``sim_s`` simulated seconds."""
        return sim_s / self.time_scale

    def sim_s(self, wall_s: float) -> float:
        """The simulated length of ``wall_s`` wall-clock seconds."""
        return wall_s * self.time_scale
