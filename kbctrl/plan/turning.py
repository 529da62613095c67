"""The vessel's turning limits for the planner: radii and speeds, forwards and with the reversed wave.

The planner sees the vessel as a car-like body: it moves along its heading (forwards) or
against it (backwards, with the reversed wave, f < 0), at most as tightly curved as a
minimum turning radius, which may differ between the two directions. Both radii come from
the one model's steady turns at the input limits (:func:`kbctrl.sim.steady.steady_state`):
at every ray position x_br the trailing segment deflected as far as the actuator allows
(``|alpha| <= min(alpha_max(x_br), alpha_max_deg)``), the smallest radius
``sqrt(u^2 + v^2) / abs(r)`` over the rays. In this model the radius does not depend on ``abs(f)`` (all
forces scale with V_wave^2), but it does on the sign of f in the coupled fidelity, so the
reverse radius is searched again at f = f_min.

A uniform current makes a circle through the water a trochoid over ground.
:func:`with_current` widens the radii so that the planned circles stay feasible over ground.
"""
from __future__ import annotations

import functools
import math
import statistics
from dataclasses import dataclass, replace

from kbctrl.errors import UserError
from kbctrl.model.dynamics import CoupledTerms
from kbctrl.model.fin import alpha_max, ray_positions
from kbctrl.model.params import VesselParams
from kbctrl.sim.steady import min_turn_radius, steady_state


@dataclass(frozen=True)
class TurnLimits:
    """Smallest turning radii and cruise speeds through the water, forwards and backwards.

    Attributes
    ----------
    r_forward_m, r_reverse_m : float
        Smallest turning radius of the path (m) swimming forwards and backwards. ``r_reverse_m``
        is ``inf`` where reversing is unavailable.
    v_forward_m_s, v_reverse_m_s : float
        Speed through the water (m/s, both > 0 where available) that the planner's times use;
        ``v_reverse_m_s`` is 0 where reversing is unavailable.
    current_m_s : float
        The current speed the radii were widened for by :func:`with_current` (m/s); 0 for none.
    reverse_arcs : bool
        Whether a backing path may turn (True), or backs along straight lines only (False:
        a vessel whose backing turn the fin cannot steer, :func:`steers_astern`); the planner's
        words follow it (:func:`kbctrl.plan.reeds_shepp.leg_candidates`).
    """

    r_forward_m: float
    r_reverse_m: float
    v_forward_m_s: float
    v_reverse_m_s: float
    current_m_s: float = 0.0
    reverse_arcs: bool = True

    def __post_init__(self) -> None:
        if not (0.0 < self.r_forward_m < math.inf and self.v_forward_m_s > 0.0):
            raise UserError(f"turn limits: the forward radius ({self.r_forward_m:g} m) and speed "
                            f"({self.v_forward_m_s:g} m/s) must be positive and finite")
        if not (self.r_reverse_m > 0.0 and self.v_reverse_m_s >= 0.0 and self.current_m_s >= 0.0):
            raise UserError(f"turn limits: the reverse radius ({self.r_reverse_m:g} m) must be positive and the "
                            f"reverse speed ({self.v_reverse_m_s:g} m/s) and current ({self.current_m_s:g} m/s) "
                            "not negative")
        if (self.v_reverse_m_s > 0.0) != math.isfinite(self.r_reverse_m):
            raise UserError("turn limits: reversing needs both a finite radius and a positive speed, "
                            f"got {self.r_reverse_m:g} m and {self.v_reverse_m_s:g} m/s")

    @property
    def can_reverse(self) -> bool:
        """Whether the vessel may swim backwards."""
        return self.v_reverse_m_s > 0.0

    @property
    def r_both_m(self) -> float:
        """One radius that serves both directions (m): the larger of the two, or the forward one alone."""
        return max(self.r_forward_m, self.r_reverse_m) if self.can_reverse else self.r_forward_m

    def scaled(self, margin: float) -> TurnLimits:
        """These limits with both radii times ``margin`` (>= 1 for a margin on the model's turn)."""
        if not margin > 0.0:
            raise UserError(f"turn limits: the radius margin must be positive, got {margin:g}")
        return replace(self, r_forward_m=self.r_forward_m * margin, r_reverse_m=self.r_reverse_m * margin)

    def to_json(self) -> dict[str, float | bool | None]:
        """The limits as a small dict (``None`` for an infinite reverse radius)."""
        return {"r_forward_m": self.r_forward_m,
                "r_reverse_m": self.r_reverse_m if math.isfinite(self.r_reverse_m) else None,
                "v_forward_m_s": self.v_forward_m_s, "v_reverse_m_s": self.v_reverse_m_s,
                "current_m_s": self.current_m_s, "reverse_arcs": self.reverse_arcs}


@functools.lru_cache(maxsize=32)
def _reverse_radius_and_speed(params: VesselParams, f_min_hz: float, alpha_max_deg: float, fidelity: str,
                              terms: CoupledTerms | None) -> tuple[float, float]:
    """Smallest steady turning radius (m) at f = f_min over the rays, and ``abs(u)`` swimming straight (m/s)."""
    best = math.inf
    for x_br in ray_positions(params):
        alpha = min(float(alpha_max(x_br, params)), math.radians(alpha_max_deg))
        radius = steady_state(params, (f_min_hz, x_br, alpha), fidelity, terms).turn_radius_m
        if radius is not None:
            best = min(best, radius)
    speed = abs(steady_state(params, (f_min_hz, 0.0, 0.0), fidelity, terms).u)
    return best, speed


_forward_radius = functools.lru_cache(maxsize=32)(min_turn_radius)


@functools.lru_cache(maxsize=32)
def astern_rays(params: VesselParams, f_min_hz: float, alpha_max_deg: float, fidelity: str = "paper",
                terms: CoupledTerms | None = None) -> tuple[tuple[float, bool], ...]:
    """Each ray's breaking point and whether the fin steers the vessel there when it backs.

    Backing straight at ``f_min_hz`` (< 0), the trailing segment deflected to ``+alpha`` (half the
    ray's largest angle) first yaws the vessel one way: the sign of ``r_dot`` at ``v = r = 0``, the
    fin's own moment. The fin steers at that ray where the steady turn at the same input goes the
    same way. Where it goes the other way an unstable yaw mode, not the fin, sets the turn (the
    coupled fidelity's Munk moment at the rays near the tail: from rest the yaw first goes the
    fin's way, then reverses and settles on the other side), and a controller that steers by
    the fin's first response turns the vessel the wrong way. A segment centred on midship,
    which exerts no moment, is left out. Empty where reversing is unavailable.
    """
    import numpy as np

    from kbctrl.model.dynamics import model_for, param_vector
    if not f_min_hz < 0.0:
        return ()
    model = model_for(params, fidelity, terms)
    p = param_vector(params)
    u_back = steady_state(params, (f_min_hz, 0.0, 0.0), fidelity, terms).u
    out = []
    for x_br in ray_positions(params):
        alpha = 0.5 * min(float(alpha_max(x_br, params)), math.radians(alpha_max_deg))
        a = (f_min_hz, x_br, alpha)
        r_dot = float(np.asarray(model.dynamics([0.0, 0.0, 0.0, u_back, 0.0, 0.0], a, p, [0.0, 0.0]))[5, 0])
        r_steady = steady_state(params, a, fidelity, terms).r
        if abs(r_dot) < 1e-12 or abs(r_steady) < 1e-9:
            continue
        out.append((float(x_br), (r_dot > 0.0) == (r_steady > 0.0)))
    return tuple(out)


def steers_astern(params: VesselParams, f_min_hz: float, alpha_max_deg: float, fidelity: str = "paper",
                  terms: CoupledTerms | None = None) -> bool:
    """Whether the fin steers the vessel when it backs at every ray (:func:`astern_rays`), so that
    a backing arc can be steered whatever the breaking point. False where reversing is unavailable.
    """
    rays = astern_rays(params, f_min_hz, alpha_max_deg, fidelity, terms)
    return bool(rays) and all(ok for _, ok in rays)


def astern_breaking_point(params: VesselParams, f_min_hz: float, alpha_max_deg: float, nominal_m: float,
                          fidelity: str = "paper", terms: CoupledTerms | None = None) -> float:
    """The breaking point (m) to back at: ``nominal_m`` where the fin steers astern at the ray nearest
    it (:func:`astern_rays`), else the middle one of the rays where it does, else ``nominal_m``.

    The middle, not an end: at the first steering ray the fin's first moment is near zero, and at
    the last the whole fin is deflected, by the smallest angle the coupling allows. Shipped vessel,
    coupled fidelity at f = -2 Hz: the fin steers astern from 0.16 m to 0.30 m, the middle 0.23 m
    (forwards its best rays are the short trailing segments, 0.02-0.14 m).
    """
    rays = astern_rays(params, f_min_hz, alpha_max_deg, fidelity, terms)
    if not rays:
        return float(nominal_m)
    nearest = min(rays, key=lambda r: abs(r[0] - nominal_m))
    steering = [x for x, ok in rays if ok]
    if nearest[1] or not steering:
        return float(nominal_m)
    return float(statistics.median(steering))


def turn_limits(params: VesselParams, *, u_ref_m_s: float, f_min_hz: float, alpha_max_deg: float,
                fidelity: str = "paper", terms: CoupledTerms | None = None, margin: float = 1.0) -> TurnLimits:
    """The turning limits of the model at the MPC's input limits.

    Parameters
    ----------
    params : VesselParams
    u_ref_m_s : float
        Forward cruise speed through the water (m/s): the MPC's ``u_ref_m_s``.
    f_min_hz : float
        The MPC's lowest wave frequency (Hz). Below 0 the vessel may reverse, at the speed
        ``abs(u)`` it swims straight at f_min; at 0 or above reversing is unavailable.
    alpha_max_deg : float
        The MPC's largest trailing-segment angle (deg).
    fidelity, terms :
        As in :func:`kbctrl.model.build_model`.
    margin : float
        Factor on both radii (the MPC's ``turn_margin`` for a planner that leaves it room).

    Returns
    -------
    TurnLimits

    Raises
    ------
    UserError
        For a non-positive speed or margin, or where no steady state exists
        (:class:`kbctrl.sim.steady.SteadyStateError`).
    """
    if not u_ref_m_s > 0.0:
        raise UserError(f"turn limits: u_ref must be positive, got {u_ref_m_s:g} m/s")
    r_forward = _forward_radius(params, float(alpha_max_deg), fidelity, terms)
    if f_min_hz < 0.0:
        r_reverse, v_reverse = _reverse_radius_and_speed(params, float(f_min_hz), float(alpha_max_deg), fidelity,
                                                         terms)
    else:
        r_reverse, v_reverse = math.inf, 0.0
    return TurnLimits(r_forward, r_reverse, float(u_ref_m_s), v_reverse).scaled(margin)


def current_radius_m(radius_m: float, speed_m_s: float, current_m_s: float) -> float:
    """Smallest ground-track circle (m) a vessel can follow in a uniform current.

    Parameters
    ----------
    radius_m : float
        Smallest turning radius through the water, at ``speed_m_s``: the largest turn rate is
        ``omega = speed_m_s / radius_m``.
    speed_m_s, current_m_s : float
        Speed through the water v and the current's speed c (m/s), ``c < v``.

    Returns
    -------
    float
        ``radius_m (1 + c / v)^2``.

    Notes
    -----
    The ground velocity is ``V = v t(psi) + c``. Turning at rate omega, the ground track's
    curvature is ``|V x V'| / |V|^3 = omega v (v + c cos(phi)) / (v^2 + c^2 + 2 v c cos(phi))^(3/2)``
    with phi the angle between heading and current. With e = c / v < 1 this falls
    monotonically in cos(phi): its derivative has the sign of e^2 - 2 - e cos(phi) < 0.
    The tightest ground curve the vessel can fly is therefore widest heading downstream
    (phi = 0), with radius R (1 + e)^2, and tightest heading upstream, R (1 - e)^2. A circle
    over ground meets the current at every angle, so it is followable all the way round
    only with a radius of at least R (1 + e)^2.
    """
    if not 0.0 <= current_m_s < speed_m_s:
        raise UserError(f"current margin: the current ({current_m_s:g} m/s) must be below the speed through "
                        f"the water ({speed_m_s:g} m/s)")
    return radius_m * (1.0 + current_m_s / speed_m_s) ** 2


def with_current(limits: TurnLimits, current_speed_m_s: float) -> TurnLimits:
    """Turning limits with the radii widened for a uniform current of the given speed.

    Each direction's radius becomes ``R (1 + c / v)^2`` for its own speed v
    (:func:`current_radius_m`), so that a vessel turning at its full rate through the water
    still follows the planned circle over ground whatever the current's direction. A current
    as fast as the reverse speed or faster leaves no reversing.

    The speeds stay the speeds through the water: the vessel swims at them, and
    :attr:`kbctrl.plan.path.Path.time_s` uses them as the nominal time. The ground speed lies
    between v - c and v + c; :meth:`kbctrl.plan.path.Path.time_bounds_s` gives the times at
    those bounds.

    Parameters
    ----------
    limits : TurnLimits
        Limits in still water (``current_m_s == 0``).
    current_speed_m_s : float
        The estimated current's speed (m/s), below the forward speed.

    Returns
    -------
    TurnLimits

    Raises
    ------
    UserError
        For a current at or above the forward speed, a negative one, or limits that already
        carry a current margin.
    """
    c = float(current_speed_m_s)
    if limits.current_m_s != 0.0:
        raise UserError(f"current margin: these limits already carry one for {limits.current_m_s:g} m/s")
    r_forward = current_radius_m(limits.r_forward_m, limits.v_forward_m_s, c)
    if limits.can_reverse and c < limits.v_reverse_m_s:
        r_reverse, v_reverse = current_radius_m(limits.r_reverse_m, limits.v_reverse_m_s, c), limits.v_reverse_m_s
    else:
        r_reverse, v_reverse = math.inf, 0.0
    return replace(limits, r_forward_m=r_forward, r_reverse_m=r_reverse, v_reverse_m_s=v_reverse, current_m_s=c)
