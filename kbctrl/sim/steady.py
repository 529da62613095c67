"""Steady states: the (u, v, r) a constant input settles to, and the turning radius.

The steady velocities solve ``nu_dot(u, v, r; a, p) = 0`` in still water, found
with a CasADi rootfinder (Newton) on the one model. Two facts of the model shape
how:

* At ``alpha = 0`` the model is mirror-symmetric (alpha -> -alpha mirrors v and
  r), so the steady state has v = r = 0 and only the surge balance is solved.
  The full 3-D Newton would fail there: quadratic drag and the fin's sway force
  have zero slope at v = r = 0 (docs/model.md), so its Jacobian is singular.
* For ``alpha != 0`` Newton needs a start near the answer. It gets one by
  letting the velocity dynamics run (pseudo-transient continuation: RK4 from
  rest for a few hundred seconds, which converges because the drag dissipates),
  then polishes it to ``tol``. The result therefore is the steady state the
  vessel actually reaches from rest.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from kbctrl.errors import UserError
from kbctrl.model.dynamics import NP, NU, NX, CoupledTerms, Model, model_for, param_vector
from kbctrl.model.integrators import step_chain
from kbctrl.model.params import VesselParams

SETTLE_TIME_S = 400.0   # pseudo-transient run that gives Newton its start
SETTLE_DT_S = 0.1


class SteadyStateError(UserError):
    """No steady state was found for the input.

    A user's error as far as the command line goes: with physical coefficients the vessel
    settles, so its message names the vessel config, one line and exit 2.
    """


@dataclass(frozen=True)
class SteadyState:
    """Steady body velocities for a constant input ``a`` in still water."""

    u: float
    v: float
    r: float
    a: tuple[float, float, float]
    residual: float
    """Largest |nu_dot| at the solution, in m/s^2 or rad/s^2."""

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.u, self.v)

    @property
    def turn_radius_m(self) -> float | None:
        """sqrt(u^2 + v^2) / |r|; None when the vessel does not turn."""
        if self.r == 0.0:
            return None
        return self.speed_m_s / abs(self.r)

    def as_dict(self) -> dict[str, float]:
        return {"u": self.u, "v": self.v, "r": self.r}


@functools.cache
def velocity_residual(model: Model) -> ca.Function:
    """(nu[3], a[3], p) -> nu_dot[3] in still water, heading 0 (nu_dot does not depend on it there)."""
    nu = ca.SX.sym("nu", 3)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    s_dot = model.dynamics(ca.vertcat(0, 0, 0, nu), a, p, ca.DM.zeros(2))
    return ca.Function(f"kb_nu_dot_{model.key}".replace("-", "_"), [nu, a, p], [s_dot[3:]],
                       ["nu", "a", "p"], ["nu_dot"])


@functools.cache
def _velocity_jacobian(model: Model) -> ca.Function:
    nu, a, p = ca.SX.sym("nu", 3), ca.SX.sym("a", NU), ca.SX.sym("p", NP)
    return ca.Function("kb_nu_jac", [nu, a, p], [ca.jacobian(velocity_residual(model)(nu, a, p), nu)])


def velocity_poles(params: VesselParams, state: SteadyState, fidelity: str = "paper",
                   terms: CoupledTerms | None = None) -> np.ndarray:
    """Eigenvalues (1/s) of d nu_dot / d nu at a steady state: its surge, sway and yaw modes, sorted by
    real part. At the straight run a positive one makes the vessel directionally unstable (the
    coupled fidelity's Munk moment); the paper fidelity's sway and yaw have zero slope there (its
    drags are quadratic), so its straight run is neutral."""
    jac = _velocity_jacobian(model_for(params, fidelity, terms))
    eig = np.linalg.eigvals(np.asarray(jac([state.u, state.v, state.r], state.a, param_vector(params))))
    return eig[np.lexsort((eig.imag, eig.real))]


@functools.cache
def _newton(model: Model, surge_only: bool) -> ca.Function:
    res = velocity_residual(model)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    if surge_only:
        z = ca.SX.sym("u")
        g = res(ca.vertcat(z, 0, 0), a, p)[0]
    else:
        z = ca.SX.sym("nu", 3)
        g = res(z, a, p)
    G = ca.Function("g", [z, ca.vertcat(a, p)], [g])
    return ca.rootfinder(f"kb_steady_{'surge' if surge_only else 'full'}", "newton", G,
                         {"abstol": 1e-13, "max_iter": 60, "error_on_fail": False})


def steady_state(params: VesselParams, a: ArrayLike, fidelity: str = "paper",
                 terms: CoupledTerms | None = None, tol: float = 1e-9) -> SteadyState:
    """Steady (u, v, r) for the constant input ``a = (f, x_br, alpha)``.

    Parameters
    ----------
    params : VesselParams
    a : (3,) array_like
        Wave frequency f (Hz), breaking point x_br (m), trailing-segment angle alpha (rad).
    fidelity, terms :
        As in :func:`kbctrl.model.build_model`; the current is zero.
    tol : float
        Largest accepted |nu_dot| at the solution.

    Raises
    ------
    SteadyStateError
        If the vessel does not settle (for instance an unstable coupled turn).
    """
    model = model_for(params, fidelity, terms)
    a = np.asarray(a, dtype=float).reshape(NU)
    p = param_vector(params)
    res = velocity_residual(model)
    f, x_br, alpha = a
    v_wave = f * params.wavelength_m
    if alpha == 0.0:
        if v_wave == 0.0:
            nu = np.zeros(3)  # no thrust: the vessel stays at rest
        else:
            # Start from half the wave speed: the root lies strictly between 0 and V_wave.
            u = float(_newton(model, True)(0.5 * v_wave, np.r_[a, p]))
            nu = np.array([u, 0.0, 0.0])
    else:
        try:
            nu = _settle(model, a, p)
        except SteadyStateError as exc:
            coefficients = f"c_t = {params.c_t:g}, c_d_surge = {params.c_d_surge:g}, mass = {params.m_kg:g} kg"
            raise SteadyStateError(f"{params.source}: {exc}; check the config's coefficients ({coefficients})"
                                   ) from None
        polished = np.asarray(_newton(model, False)(nu, np.r_[a, p])).ravel()
        if np.all(np.isfinite(polished)) and _norm(res, polished, a, p) <= _norm(res, nu, a, p):
            nu = polished
    residual = _norm(res, nu, a, p)
    if not residual <= tol:
        raise SteadyStateError(f"{params.source}: no steady state for f={f:g} Hz, x_br={x_br:g} m, alpha={alpha:g} rad "
                               f"(|nu_dot| = {residual:.3g} after settling and Newton)")
    return SteadyState(float(nu[0]), float(nu[1]), float(nu[2]), (float(f), float(x_br), float(alpha)), residual)


def _norm(res: ca.Function, nu, a, p) -> float:
    return float(np.max(np.abs(np.asarray(res(nu, a, p)))))


def _settle(model: Model, a: np.ndarray, p: np.ndarray) -> np.ndarray:
    n = int(round(SETTLE_TIME_S / SETTLE_DT_S))
    states = step_chain(model, SETTLE_DT_S)(np.zeros(NX), np.asfortranarray(np.tile(a.reshape(NU, 1), (1, n))),
                                             p, np.zeros(2))
    nu = states[3:, -1].copy()
    if not np.all(np.isfinite(nu)):
        raise SteadyStateError(f"the velocities diverged for input {a.tolist()}")
    return nu


def tightest_turn(params: VesselParams, alpha_max_deg: float = 90.0, fidelity: str = "paper",
                  terms: CoupledTerms | None = None) -> tuple[float, tuple[float, float, float]]:
    """The smallest steady turn over the ray positions at the largest deflection: (radius in m, input).

    At each ray x_br the trailing segment is deflected as far as the coupling
    allows (theta_end = theta_end,max, and |alpha| <= alpha_max_deg). The radius
    does not depend on f in this model (all forces scale with V_wave^2); it is
    evaluated at f = f_max, the input's f.
    """
    from kbctrl.model.fin import alpha_max, ray_positions
    best: tuple[float, tuple[float, float, float]] = (math.inf, (params.f_max_hz, 0.0, 0.0))
    for x_br in ray_positions(params):
        alpha = min(float(alpha_max(x_br, params)), math.radians(alpha_max_deg))
        a = (params.f_max_hz, float(x_br), alpha)
        radius = steady_state(params, a, fidelity, terms).turn_radius_m
        if radius is not None and radius < best[0]:  # a segment centred on midship exerts no moment
            best = (radius, a)
    return best


def min_turn_radius(params: VesselParams, alpha_max_deg: float = 90.0, fidelity: str = "paper",
                    terms: CoupledTerms | None = None) -> float:
    """Smallest steady turning radius (m) over the ray positions at the largest deflection
    (:func:`tightest_turn`)."""
    return tightest_turn(params, alpha_max_deg, fidelity, terms)[0]


TURN_IN_DT_S = 0.01
TURN_IN_MAX_S = SETTLE_TIME_S   # as long as the turn itself is given to settle


def _tightest(params: VesselParams, alpha_max_deg: float, fidelity: str,
              terms: CoupledTerms | None) -> tuple[float, float, float]:
    """The tightest steady turn's input (:func:`tightest_turn`), or a SteadyStateError where there is none."""
    radius, a = tightest_turn(params, alpha_max_deg, fidelity, terms)
    if not math.isfinite(radius):
        raise SteadyStateError(f"{params.source}: no steady turn at any ray position")
    return a


def _held(params: VesselParams, nu0: ArrayLike, a: ArrayLike, fidelity: str, terms: CoupledTerms | None) -> np.ndarray:
    """The states (6, n) after each 0.01 s RK4 step over the time a turn is given to settle, from the
    origin with body velocities ``nu0`` (u, v, r), the input ``a`` held, in still water."""
    n = int(round(TURN_IN_MAX_S / TURN_IN_DT_S))
    return np.asarray(step_chain(model_for(params, fidelity, terms), TURN_IN_DT_S)(
        np.r_[0.0, 0.0, 0.0, np.asarray(nu0, dtype=float)],
        np.asfortranarray(np.tile(np.reshape(np.asarray(a, dtype=float), (NU, 1)), (1, n))),
        param_vector(params), np.zeros(2)))


def yaw_reversal_s(params: VesselParams, f_hz: float | None = None, alpha_max_deg: float = 90.0,
                   fidelity: str = "paper", terms: CoupledTerms | None = None) -> float:
    """Time (s) to reverse the vessel's yaw: from its tightest steady turn one way
    (:func:`tightest_turn`), with the trailing segment deflected as far the other way, until
    the yaw rate has come through zero.

    RK4 at 0.01 s from the steady turn's body velocities. Every force scales with V_wave^2,
    so times scale with 1/f: the time is that of the turn's f (f_max) times f_max / ``f_hz``
    (default f_max). It measures how far ahead a controller must look to stop a turn: a vessel
    whose yaw runs on (the coupled fidelity's directionally unstable sway and yaw) takes several
    times as long as one whose yaw answers its fin (the paper model).

    Raises
    ------
    SteadyStateError
        If there is no steady turn, or the yaw rate does not come through zero within the time a
        turn is given to settle (400 s).
    """
    f, x_br, alpha = a = _tightest(params, alpha_max_deg, fidelity, terms)
    turn = steady_state(params, a, fidelity, terms)
    r = np.r_[turn.r, _held(params, (turn.u, turn.v, turn.r), (f, x_br, -alpha), fidelity, terms)[5]]
    through = np.flatnonzero(np.sign(r) != np.sign(turn.r))
    if turn.r == 0.0 or through.size == 0:
        raise SteadyStateError(f"{params.source}: the yaw rate did not reverse within {TURN_IN_MAX_S:g} s")
    k = int(through[0])
    t_s = TURN_IN_DT_S * (k - 1 + r[k - 1] / (r[k - 1] - r[k]))   # the zero between the two samples
    return float(t_s * f / (f if f_hz is None else abs(float(f_hz))))


def turn_in_distance_m(params: VesselParams, alpha_max_deg: float = 90.0, fidelity: str = "paper",
                       terms: CoupledTerms | None = None, turn: ArrayLike | None = None) -> float:
    """Distance (m) the vessel sails into its tightest turn before the yaw rate is 1 - 1/e of the turn's.

    From a steady straight run at the tightest turn's f and x_br (alpha = 0), alpha
    steps to the turn's (:func:`tightest_turn`; ``turn``: that turn's input where the
    caller has it, or another turn's) and the model runs (RK4 at 0.01 s)
    until |r| first reaches (1 - 1/e) |r_steady|; the distance is the path length
    sailed to then. Every force scales with V_wave^2, so speeds scale with f and
    times with 1/f: the distance does not depend on f. A vessel whose yaw answers
    slowly (more inertia, less fin moment) sails further before it turns, which an
    arc entered from a straight at once cannot allow for.

    Raises
    ------
    SteadyStateError
        If the yaw rate does not get there within the time the turn is given to settle (400 s).
    """
    if turn is None:
        a = _tightest(params, alpha_max_deg, fidelity, terms)
    else:
        f_t, x_t, al_t = np.asarray(turn, dtype=float).reshape(NU)
        a = (float(f_t), float(x_t), float(al_t))
    f, x_br, _ = a
    u0 = steady_state(params, (f, x_br, 0.0), fidelity, terms).u
    r_steady = steady_state(params, a, fidelity, terms).r
    states = _held(params, (u0, 0.0, 0.0), a, fidelity, terms)
    r_abs = np.r_[0.0, np.abs(states[5])]
    target = (1.0 - math.exp(-1.0)) * abs(r_steady)
    there = np.flatnonzero(r_abs >= target)
    if there.size == 0:
        raise SteadyStateError(f"{params.source}: the yaw rate did not build up within {TURN_IN_MAX_S:g} s")
    k = int(there[0])
    speed = np.r_[u0, np.hypot(states[3, :k], states[4, :k])]
    sailed = np.r_[0.0, np.cumsum(TURN_IN_DT_S * (speed[1:] + speed[:-1]) / 2.0)]   # trapezoidal, at each state
    # the crossing between the last two states, |r| linear between them
    share = (target - r_abs[k - 1]) / (r_abs[k] - r_abs[k - 1])
    return float(sailed[k - 1] + share * (sailed[k] - sailed[k - 1]))
