"""Trim points and exact linearisations of the one model, as python-control StateSpace systems.

A trim is an operating point of the model: the steady straight swim at wave
frequency ``f0`` with the trailing segment of length ``x_br0 > 0`` at
``alpha = 0`` (v = r = 0, found by :func:`kbctrl.sim.steady.steady_state`), or,
as an option, a steady turn at ``alpha0 != 0`` (there only the velocities
(u, v, r) are steady; the heading grows at r0). :func:`linearize` takes the
exact Jacobians of ``model.dynamics`` of either fidelity with CasADi's
algorithmic differentiation (no finite differences),

    A = d s_dot / d s,   B = d s_dot / d a   at (s0, a0),   C = I, D = 0,

and returns them as ``control.StateSpace`` with the model's state, input and
output names (kbctrl.model), continuous or sampled (zero-order hold).

Every rate of the linearisation scales with the wave speed: all forces are
quadratic in velocity and u0 is proportional to f0, so A(f0) = (f0 / f1) A(f1)
up to the kinematic rows and the loops at f0 are the loops at f1 in a time
scaled by f1 / f0 (kbctrl.design.pid uses this to schedule its crossovers).

The paper fidelity's missing damping (docs/model.md): quadratic drag
``Y_vv |v| v`` and ``N_rr |r| r`` has zero slope at v = r = 0, and so does the
fin's sway force at alpha = 0, so at a straight trim A has no sway or yaw
damping: heading is a double integrator driven by alpha (and alpha has no
authority if x_br0 = 0, which is why x_br0 > 0 is required). A design model
needs a stated answer to "how damped is yaw?". :func:`equivalent_damping`
gives it as the describing-function gain of the model's own sway and yaw
accelerations for a sinusoid of a stated amplitude:

    N(A) = 1 / (pi A) * integral_0^{2 pi} g(A sin th) sin th d th,

where ``g(dv) = v_dot(v0 + dv) - v_dot(v0)`` is evaluated through
``model.dynamics`` (so no drag law is written twice here). For quadratic drag
this is the classical ``N = -(8 / (3 pi)) Y_vv A / (m (1 + A_sway))`` (the
first harmonic of ``A^2 sin|sin|`` is ``8 A^2 / (3 pi)``); the tests check the
two agree. The describing function is the right equivalent for an oscillation
of amplitude A: it matches the energy dissipated per cycle. The tangent slope
``2 Y_vv A`` would overstate the damping by 3 pi / 4 = 2.4 times, the secant
``Y_vv A`` by 1.2 times. The amplitude is stated as a fraction of the steady
turn at full deflection (alpha_max at x_br0, same f0), so that it scales with
the turn rates the vessel can reach across the envelope: ``v_amp = frac |v_turn|``,
``r_amp = frac |r_turn|``. ``method="none"`` uses the exact Jacobian alone.

The coupled fidelity is different: its A has linear sway and yaw damping of
its own (the fin's slender-body lift, linear in u) and, at straight cruise,
an unstable sway-yaw pole (the reduced Munk moment and the lift at the fin's
leading edge). What the describing function adds there is only the strip
cross-flow drag's (the one term with zero slope at v = r = 0; the added
damping is always the describing function minus the exact slope), and it
would move the unstable pole towards the origin: at 2 Hz from +0.263 to
+0.185 1/s. Near straight swimming, where the controller must hold the
instability, the cross-flow does nothing, so a design on that model would be
designed for a plant more stable than the one it meets. The shipped configs
therefore design the coupled fidelity on the exact Jacobian (``method:
none``), and every output says which damping was used.

The exact A and B stay as they are; the design model is
``A_design = A + diag(0, 0, 0, 0, -d_v, -d_r)`` with the added damping
``d_v, d_r`` (1/s) of :class:`EquivalentDamping`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np

from kbctrl.errors import UserError
from kbctrl.model.dynamics import INPUT_NAMES, NC, NP, NU, NX, STATE_NAMES, CoupledTerms, Model, model_for, param_vector
from kbctrl.model.fin import alpha_max
from kbctrl.model.params import VesselParams
from kbctrl.sim.steady import steady_state

CRUISE_F_HZ = (0.5, 3.0)
"""The cruise envelope of wave frequencies (Hz): the range the paper tested."""

DAMPING_METHODS = ("describing_function", "none")
I_U, I_V, I_R, I_PSI = 3, 4, 5, 2      # indices in s = (x, y, psi, u, v, r)
I_F, I_XBR, I_ALPHA = 0, 1, 2          # indices in a = (f, x_br, alpha)


@dataclass(frozen=True)
class Trim:
    """An operating point: state s0 (6,) and input a0 (3,) in the model's order (kbctrl.model)."""

    s: np.ndarray
    a: np.ndarray
    residual: float
    """Largest |nu_dot| at the trim (m/s^2 or rad/s^2)."""
    kind: str
    """"straight" (an equilibrium of s except x, y) or "turn" (an equilibrium of u, v, r only)."""

    @property
    def f0_hz(self) -> float:
        return float(self.a[I_F])

    @property
    def x_br0_m(self) -> float:
        return float(self.a[I_XBR])

    @property
    def u0_m_s(self) -> float:
        return float(self.s[I_U])

    def as_dict(self) -> dict:
        return {"kind": self.kind, "state": self.s.tolist(), "input": self.a.tolist(),
                "state_names": list(STATE_NAMES), "input_names": list(INPUT_NAMES),
                "residual": self.residual}


def check_operating_point(params: VesselParams, f0_hz: float, x_br0_m: float) -> None:
    """Raise :class:`UserError` unless f0 lies in the cruise envelope and 0 < x_br0 <= L_fin."""
    lo, hi = CRUISE_F_HZ[0], min(CRUISE_F_HZ[1], params.f_max_hz)
    if not (math.isfinite(f0_hz) and lo <= f0_hz <= hi):
        raise UserError(f"f0 = {f0_hz:g} Hz is outside the cruise envelope [{lo:g}, {hi:g}] Hz")
    if not (math.isfinite(x_br0_m) and 0 < x_br0_m <= params.l_fin_m):
        raise UserError(f"x_br0 = {x_br0_m:g} m must lie in (0, L_fin = {params.l_fin_m:g}] m: at x_br0 = 0 "
                        "the trailing segment, and with it alpha's yaw authority, vanishes")


def trim_straight(params: VesselParams, f0_hz: float, x_br0_m: float, fidelity: str = "paper",
                  terms: CoupledTerms | None = None) -> Trim:
    """Straight swimming at f0 with the trailing segment of length x_br0 at alpha = 0.

    Parameters
    ----------
    f0_hz : float
        Wave frequency in Hz, inside :data:`CRUISE_F_HZ`.
    x_br0_m : float
        Breaking point in m, 0 < x_br0 <= L_fin.

    Returns
    -------
    Trim
        s0 = (0, 0, 0, u0, 0, 0), a0 = (f0, x_br0, 0).
    """
    check_operating_point(params, f0_hz, x_br0_m)
    st = steady_state(params, (f0_hz, x_br0_m, 0.0), fidelity=fidelity, terms=terms)
    return Trim(np.array([0.0, 0.0, 0.0, st.u, st.v, st.r]), np.array([f0_hz, x_br0_m, 0.0]),
                st.residual, "straight")


def trim_turn(params: VesselParams, f0_hz: float, x_br0_m: float, alpha0_rad: float,
              fidelity: str = "paper", terms: CoupledTerms | None = None) -> Trim:
    """A steady turn at (f0, x_br0, alpha0): (u, v, r) steady, heading 0 at the instant of linearisation."""
    check_operating_point(params, f0_hz, x_br0_m)
    a_max = float(alpha_max(x_br0_m, params))
    if not abs(alpha0_rad) <= a_max:
        raise UserError(f"alpha0 = {math.degrees(alpha0_rad):g} deg exceeds alpha_max(x_br0) = "
                        f"{math.degrees(a_max):.2f} deg (x_br |tan alpha| <= h_ref sin theta_end_max)")
    st = steady_state(params, (f0_hz, x_br0_m, alpha0_rad), fidelity=fidelity, terms=terms)
    return Trim(np.array([0.0, 0.0, 0.0, st.u, st.v, st.r]), np.array([f0_hz, x_br0_m, alpha0_rad]),
                st.residual, "straight" if alpha0_rad == 0 else "turn")


@functools.cache
def trim(params: VesselParams, f0_hz: float, x_br0_m: float, alpha0_rad: float = 0.0, fidelity: str = "paper",
         terms: CoupledTerms | None = None) -> Trim:
    """The operating point at (f0, x_br0, alpha0): straight swimming at alpha0 = 0, else a steady turn.

    Parameters
    ----------
    params : VesselParams
    f0_hz : float
        Wave frequency in Hz, inside the cruise envelope.
    x_br0_m : float
        Breaking point in m, 0 < x_br0 <= L_fin.
    alpha0_rad : float
        Trailing-segment angle in rad; ``|alpha0| <= alpha_max(x_br0)``.
    fidelity, terms :
        The model, as in :func:`kbctrl.model.build_model`.

    Returns
    -------
    Trim
        The steady state s0 (heading 0 at the instant of linearisation) and the input a0.
    """
    if alpha0_rad == 0.0:
        return trim_straight(params, f0_hz, x_br0_m, fidelity, terms)
    return trim_turn(params, f0_hz, x_br0_m, alpha0_rad, fidelity, terms)


def jacobian_function(model: Model) -> ca.Function:
    """(s, a, p, c) -> (A = d s_dot/d s (6x6), B = d s_dot/d a (6x3)), by algorithmic differentiation."""
    s = ca.SX.sym("s", NX)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    c = ca.SX.sym("c", NC)
    s_dot = model.dynamics(s, a, p, c)
    return ca.Function(f"kb_jac_{model.key}".replace("-", "_"), [s, a, p, c],
                       [ca.jacobian(s_dot, s), ca.jacobian(s_dot, a)], ["s", "a", "p", "c"], ["A", "B"])


@dataclass(frozen=True)
class EquivalentDamping:
    """The linear sway and yaw damping added to the exact Jacobian for design.

    ``sway_1_s`` and ``yaw_1_s`` (1/s, >= 0) are subtracted from A[v, v] and
    A[r, r]; ``sway_n_s_m`` (N s/m) and ``yaw_n_m_s`` (N m s/rad) are the same
    damping as forces, for reading against Y_vv and N_rr.
    """

    method: str
    amplitude_frac: float
    v_amp_m_s: float
    r_amp_rad_s: float
    sway_1_s: float
    yaw_1_s: float
    sway_n_s_m: float
    yaw_n_m_s: float
    full_turn: dict = field(default_factory=dict)
    """The steady turn at alpha_max(x_br0) that sets the amplitudes: u, v, r and alpha."""
    fidelity: str = "paper"

    @property
    def matrix(self) -> np.ndarray:
        """The (6, 6) addition to A: -sway_1_s at (v, v), -yaw_1_s at (r, r)."""
        d = np.zeros((NX, NX))
        d[I_V, I_V] = -self.sway_1_s
        d[I_R, I_R] = -self.yaw_1_s
        return d

    def as_dict(self) -> dict:
        return {"method": self.method, "amplitude_frac": self.amplitude_frac,
                "v_amp_m_s": self.v_amp_m_s, "r_amp_rad_s": self.r_amp_rad_s,
                "sway_1_s": self.sway_1_s, "yaw_1_s": self.yaw_1_s,
                "sway_n_s_m": self.sway_n_s_m, "yaw_n_m_s": self.yaw_n_m_s,
                "full_turn": self.full_turn, "fidelity": self.fidelity, "note": self.note,
                "design_model": "A_design = A + diag(0, 0, 0, 0, -sway_1_s, -yaw_1_s); A and B are exact"}

    @property
    def note(self) -> str:
        """One sentence on what the design model's damping is, for this fidelity."""
        if self.method == "none" and self.fidelity == "coupled":
            return ("exact Jacobian: the fin's slender-body lift gives linear sway and yaw damping and the "
                    "sway-yaw mode is unstable; the cross-flow drag's describing function is not added, "
                    "since it would hide part of the instability the controller must hold near straight swimming")
        if self.method == "none":
            return "exact Jacobian: no damping added (the paper fidelity's sway and yaw are then undamped)"
        what = "quadratic drag" if self.fidelity == "paper" else "strip cross-flow drag (the lift is in A already)"
        return (f"describing function of the {what} at {self.amplitude_frac:g} x the steady turn at full "
                "deflection, added to the exact A for design")


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(24)


def describing_function(model: Model, params: VesselParams, trim: Trim, index: int, amplitude: float) -> float:
    """Describing-function gain d s_dot[index] / d s[index] for a sinusoid of ``amplitude`` about the trim.

    Gauss-Legendre on each half period: the integrand is smooth there (a
    quadratic drag law only kinks where the velocity crosses zero, at the
    half-period boundaries when the trim velocity is zero). Units: 1/s.
    """
    if amplitude <= 0:
        raise ValueError(f"the amplitude must be positive, got {amplitude}")
    theta = np.r_[(_GL_NODES + 1) * math.pi / 2, (_GL_NODES + 3) * math.pi / 2]
    weights = np.r_[_GL_WEIGHTS, _GL_WEIGHTS] * math.pi / 2
    n = theta.size
    states = np.tile(trim.s.reshape(NX, 1), (1, n))
    states[index] += amplitude * np.sin(theta)
    dyn = model.dynamics.map(n)
    p = param_vector(params)
    g = np.asarray(dyn(states, np.tile(trim.a.reshape(NU, 1), (1, n)), np.tile(p.reshape(NP, 1), (1, n)),
                       np.zeros((NC, n))))[index]
    g0 = float(np.asarray(model.dynamics(trim.s, trim.a, p, np.zeros(NC)))[index, 0])
    return float(np.sum(weights * (g - g0) * np.sin(theta)) / (math.pi * amplitude))


def equivalent_damping(params: VesselParams, trim: Trim, A: np.ndarray, method: str = "describing_function",
                       amplitude_frac: float = 0.5, fidelity: str = "paper",
                       terms: CoupledTerms | None = None) -> EquivalentDamping:
    """The sway and yaw damping to add to the exact A for a design model (see the module docstring).

    Parameters
    ----------
    trim : Trim
    A : (6, 6) ndarray
        The exact Jacobian at the trim.
    method : {"describing_function", "none"}
    amplitude_frac : float
        Amplitudes as a fraction of |v| and |r| of the steady turn at alpha_max(x_br0), in (0, 1].
    """
    if method not in DAMPING_METHODS:
        raise UserError(f"unknown damping method {method!r}: expected one of {', '.join(DAMPING_METHODS)}")
    m_v = params.m_kg * (1 + params.a_sway)
    i_r = params.i_z_kg_m2 * (1 + params.a_yaw)
    if method == "none":
        return EquivalentDamping(method, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, {}, fidelity)
    if not 0 < amplitude_frac <= 1:
        raise UserError(f"the damping amplitude fraction must lie in (0, 1], got {amplitude_frac:g}")
    a_full = float(alpha_max(trim.x_br0_m, params))
    turn = steady_state(params, (trim.f0_hz, trim.x_br0_m, a_full), fidelity=fidelity, terms=terms)
    v_amp = amplitude_frac * abs(turn.v)
    r_amp = amplitude_frac * abs(turn.r)
    model = model_for(params, fidelity, terms)
    d_v = float(A[I_V, I_V]) - describing_function(model, params, trim, I_V, v_amp)
    d_r = float(A[I_R, I_R]) - describing_function(model, params, trim, I_R, r_amp)
    return EquivalentDamping(method, amplitude_frac, v_amp, r_amp, d_v, d_r, d_v * m_v, d_r * i_r,
                             {"u": turn.u, "v": turn.v, "r": turn.r, "alpha": a_full}, fidelity)


@dataclass(frozen=True)
class Linearization:
    """Exact A, B (and C = I, D = 0) at a trim, with the damping a design adds."""

    trim: Trim
    A: np.ndarray
    B: np.ndarray
    damping: EquivalentDamping
    fidelity: str

    @property
    def A_design(self) -> np.ndarray:
        """A plus the equivalent damping: the model the controllers are designed on."""
        return self.A + self.damping.matrix

    @property
    def open_loop_poles(self) -> np.ndarray:
        """Eigenvalues of the exact A (1/s), sorted by real part: the vessel's own modes at the trim."""
        eig = np.linalg.eigvals(self.A)
        return eig[np.lexsort((eig.imag, eig.real))]

    def ss(self, design: bool = True) -> control.StateSpace:
        """Continuous-time StateSpace (design model by default; ``design=False``: the exact A)."""
        A = self.A_design if design else self.A
        return control.ss(A, self.B, np.eye(NX), np.zeros((NX, NU)), states=list(STATE_NAMES),
                          inputs=list(INPUT_NAMES), outputs=list(STATE_NAMES),
                          name="knifebot_design" if design else "knifebot_exact")

    def discrete(self, dt_s: float, design: bool = True) -> control.StateSpace:
        """The same system sampled with a zero-order hold at ``dt_s`` seconds."""
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        return control.sample_system(self.ss(design), dt_s, method="zoh")


def linearize(params: VesselParams, trim: Trim, fidelity: str = "paper", terms: CoupledTerms | None = None,
              damping: str = "describing_function", amplitude_frac: float = 0.5) -> Linearization:
    """Exact Jacobians of the model at ``trim``, and the equivalent damping for design.

    Returns
    -------
    Linearization
        ``A`` (6, 6) and ``B`` (6, 3) in the model's order s = (x, y, psi, u, v, r),
        a = (f, x_br, alpha); ``damping`` as :func:`equivalent_damping`.
    """
    model = model_for(params, fidelity, terms)
    A, B = jacobian_function(model)(trim.s, trim.a, param_vector(params), np.zeros(NC))
    A, B = np.asarray(A), np.asarray(B)
    eq = equivalent_damping(params, trim, A, damping, amplitude_frac, fidelity, terms)
    return Linearization(trim, A, B, eq, fidelity)
