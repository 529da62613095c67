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


def min_turn_radius(params: VesselParams, alpha_max_deg: float = 90.0, fidelity: str = "paper",
                    terms: CoupledTerms | None = None) -> float:
    """Smallest steady turning radius (m) over the ray positions at the largest deflection.

    At each ray x_br the trailing segment is deflected as far as the coupling
    allows (theta_end = theta_end,max, and |alpha| <= alpha_max_deg). The radius
    does not depend on f in this model (all forces scale with V_wave^2); it is
    evaluated at f = f_max.
    """
    from kbctrl.model.fin import alpha_max, ray_positions
    best = math.inf
    for x_br in ray_positions(params):
        alpha = min(float(alpha_max(x_br, params)), math.radians(alpha_max_deg))
        radius = steady_state(params, (params.f_max_hz, x_br, alpha), fidelity, terms).turn_radius_m
        if radius is not None:  # a segment centred on midship (x_br = 2 l_te) exerts no moment
            best = min(best, radius)
    return best
