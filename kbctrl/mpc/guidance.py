"""Waypoint guidance for the MPC: which segment each predicted stage follows, and how.

The MPC follows the course with a line-of-sight (LOS) reference evaluated on
its own predicted positions, not a time-indexed trajectory, so it never falls
behind and never cuts a corner to catch up with a clock. For every stage of the
horizon this module sets the stage's parameters from the previous plan:

* the segment it follows: the active one, or the next once the predicted
  position has entered the active waypoint's acceptance circle. The horizon
  therefore sees a corner coming and the plan turns into it early;
* its heading reference: LOS on the segment (Fossen's lookahead-based LOS,
  direction ``lookahead * t - e * n``, with cross-track cost), or pursuit of the
  waypoint itself over the last lookahead of the segment (so a short segment or
  an overshoot still ends in the acceptance circle);
* turn round: when the reference points more than TURN_ROUND_DEG away from the
  heading, the vessel points away from its path. The chordal heading cost then
  has little gradient telling which way to turn (none dead astern), and over the
  horizon the cross-track cost prefers not to move at all, since every metre
  swum first takes it further off. The turn's side is then fixed (the side of
  the waypoint, starboard when it is dead astern) and the cross-track cost is
  off; each stage whose predicted heading (from the previous plan) is still
  more than 90 deg from its LOS reference gets a reference 90 deg off its
  predicted heading on that side, and the stages predicted to have come round
  follow the LOS reference itself. The plan therefore sees where the turn ends
  and counter-steers in time: a vessel that is slow to stop a turn (the
  coupled fidelity, directionally unstable) would otherwise build up its full
  turn rate and overshoot the path by tens of degrees (measured);
* escape: a waypoint inside the minimum turning circle on either side cannot
  be reached by turning towards it (the vessel would orbit it). The reference
  then holds the present heading until the waypoint is outside both circles,
  and pursuit takes over. In this model the steady turning radius does not
  depend on speed (all forces scale with V_wave^2), so slowing down alone
  does not tighten the turn: the vessel has to open the distance first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kbctrl.model.geometry import cross_track, ssa
from kbctrl.mpc.course import Course
from kbctrl.mpc.progress import FollowsProgress, WaypointProgress

# Layout of one stage's parameter vector: the tangent line (P0, T) whose LOS gives the course, the
# waypoint pursued (W), the mode weights (LOS, pursuit, fixed heading H), the cross-track weight,
# the speed through the water as a multiple of u_ref (negative when reversing), the direction
# the vessel points relative to its course over ground (+1 forwards, -1 reversing) and the LOS
# lookahead (m): each guidance's own (lookahead_m for the waypoint LOS, plan_lookahead_m on a plan).
P0X, P0Y, TX, TY, WX, WY, M_LOS, M_PUR, M_FIX, HX, HY, W_CTE, U_SCALE, DIR, LOOK = range(15)
N_STAGE_PARAMS = 15
TURN_ROUND_DEG = 100.0


def los_direction(p0_n, p0_e, t_n, t_e, north, east, lookahead_m):
    """Fossen's lookahead-based line of sight: the direction ``lookahead t - e n`` and the cross-track error e.

    ``n = (-t_e, t_n)`` is the segment's left normal, so a vessel to the right of the path
    (e > 0) is steered back to its left. The direction is not normalised. Plain arithmetic:
    the numpy guidance and the MPC's CasADi cost call this one law.
    """
    e = cross_track(p0_n, p0_e, t_n, t_e, north, east)
    return lookahead_m * t_n + e * t_e, lookahead_m * t_e - e * t_n, e


@dataclass
class Guidance(FollowsProgress):
    """Line of sight on the straight legs between waypoints, with turn-round and escape rules.

    Its waypoint progress (``progress``) is advanced by the controller that owns it.
    """

    course: Course
    lookahead_m: float
    r_turn_m: float
    """Minimum steady turning radius times the margin (m)."""
    progress: WaypointProgress = field(init=False)
    rule: str = "circle"

    def __post_init__(self) -> None:
        self.progress = WaypointProgress(self.course.waypoints_m, self.course.radii_m, self.rule,
                                         start_m=np.asarray(self.course.start_xy_m))

    def inside_turning_circle(self, xy: np.ndarray, psi: float, target: np.ndarray) -> bool:
        r = self.r_turn_m
        sn, cs = -math.sin(psi) * r, math.cos(psi) * r      # the starboard normal, times the radius
        dx, dy = float(target[0]) - float(xy[0]), float(target[1]) - float(xy[1])
        return any(math.hypot(dx - side * sn, dy - side * cs) < r for side in (1.0, -1.0))

    def stage_params(self, xy_pred: np.ndarray, xy0: np.ndarray, psi0: float,
                     psi_pred: np.ndarray | None = None, t_s: float = 0.0) -> np.ndarray:
        """Parameters of each stage (len(xy_pred), N_STAGE_PARAMS) from the predicted positions of the previous plan.

        ``psi_pred`` are the previous plan's predicted headings (default: the
        present heading at every stage); a turn round uses them to end the turn.
        ``t_s`` (the time) is not used: the planned-path guidance takes it.
        """
        c = self._segments()
        n = len(xy_pred)
        psi_pred = np.full(n, psi0) if psi_pred is None else np.asarray(psi_pred, dtype=float)
        out = np.zeros((n, N_STAGE_PARAMS))
        out[:, U_SCALE] = 1.0
        out[:, DIR] = 1.0
        out[:, LOOK] = self.lookahead_m
        last = self.course.n - 1
        i = min(self.active, last)
        escape = self.inside_turning_circle(xy0, psi0, self.course.waypoints_m[i])
        turn_round = None if escape else self._turn_round(xy0, psi0, i, c)
        seg = np.empty(n, dtype=int)
        mode = np.empty(n, dtype=int)  # 0 LOS, 1 pursuit, 2 fixed heading
        psi_fix = np.full(n, psi0)
        cte = np.ones(n, dtype=bool)
        # Plain floats in the loop: numpy's scalar indexing would cost more than the arithmetic.
        p0s, ts, lengths, wps, r2s = c["lists"]
        active = self.active
        for k, (px, py) in enumerate(xy_pred.tolist()):
            seg[k] = i
            (p0n, p0e), (tn, te) = p0s[i], ts[i]
            along = (px - p0n) * tn + (py - p0e) * te
            mode[k] = 0 if along <= lengths[i] - self.lookahead_m else 1
            if i == active and escape:
                mode[k] = 2
            elif i == active and turn_round is not None:
                cte[k] = False
                ref = self._reference(i, mode[k], np.array([px, py]), c)
                if abs(ssa(math.atan2(ref[1], ref[0]) - psi_pred[k])) > math.pi / 2:
                    mode[k] = 2
                    psi_fix[k] = psi_pred[k] + turn_round * math.pi / 2
            # Later stages follow the next segment once the plan enters this waypoint's circle.
            wx, wy = wps[i]
            if i < last and (px - wx) ** 2 + (py - wy) ** 2 <= r2s[i]:
                i += 1
        out[:, [P0X, P0Y]] = c["p0"][seg]
        out[:, [TX, TY]] = c["t"][seg]
        out[:, [WX, WY]] = self.course.waypoints_m[seg]
        out[:, M_LOS] = mode == 0
        out[:, W_CTE] = (mode == 0) & cte
        out[:, M_PUR] = mode == 1
        out[:, M_FIX] = mode == 2
        out[mode == 2, HX] = np.cos(psi_fix[mode == 2])
        out[mode == 2, HY] = np.sin(psi_fix[mode == 2])
        return out

    def _reference(self, i: int, mode: int, xy: np.ndarray, c: dict) -> np.ndarray:
        """The LOS (mode 0) or pursuit (mode 1) direction at ``xy`` on segment i, as the MPC's cost has it."""
        if mode == 1:
            return self.course.waypoints_m[i] - xy
        p0, t = c["p0"][i], c["t"][i]
        d_n, d_e, _ = los_direction(p0[0], p0[1], t[0], t[1], xy[0], xy[1], self.lookahead_m)
        return np.array([d_n, d_e])

    def _turn_round(self, xy0: np.ndarray, psi0: float, i: int, c: dict) -> float | None:
        """+1 (starboard) or -1 (port) if the LOS reference lies more than TURN_ROUND_DEG off the heading."""
        ref = self._reference(i, 0, xy0, c)
        h = np.array([np.cos(psi0), np.sin(psi0)])
        if np.dot(ref, h) >= np.cos(np.radians(TURN_ROUND_DEG)) * np.linalg.norm(ref):
            return None
        to_wp = self.course.waypoints_m[i] - xy0
        side = h[0] * to_wp[1] - h[1] * to_wp[0]  # > 0: the waypoint lies to starboard
        return -1.0 if side < -1e-9 else 1.0

    def _segments(self) -> dict:
        if not hasattr(self, "_seg_cache"):
            parts = [self.course.segment(i) for i in range(self.course.n)]
            cc: dict[str, Any] = {"p0": np.array([p[0] for p in parts]), "t": np.array([p[1] for p in parts]),
                                  "length": np.array([p[2] for p in parts])}
            self._seg_cache = cc
            cc["lists"] = (cc["p0"].tolist(), cc["t"].tolist(), cc["length"].tolist(),
                           np.asarray(self.course.waypoints_m, dtype=float).tolist(),
                           (np.asarray(self.course.radii_m, dtype=float) ** 2).tolist())
        return self._seg_cache
