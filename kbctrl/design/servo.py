"""What the LQR and PID controllers share: the input envelope, references and the linear-law form.

Both controllers steer surge speed u with the wave frequency f and heading
psi with the trailing-segment angle alpha, around a straight trim
(f0, x_br0, alpha = 0), with x_br held at x_br0. Their commands are saturated to

    f_min <= f <= f_max,     |alpha| <= alpha_max(x_br0) = atan(h_ref sin(theta_end,max) / x_br0),

the second being the fin's coupling x_br |tan alpha| <= h_ref
sin(theta_end,max) (docs/model.md, kbctrl.model.fin) at the held x_br0. There are no rate limits: the model has
no actuator dynamics (the fin's rays re-shape the wave within a wave period,
0.3 to 2 s, while the heading loop's time scales are tens of seconds).

For analysis each controller also gives its linear law (:class:`LinearLaw`),
the state-space form of the unsaturated controller in deviations from the trim:

    xc' = Ac xc + Br dr + By dy,     da = Cc xc + Dr dr + Dy dy,

with references dr = (u_ref - u0, psi_ref - psi0), measurements
dy = (psi, u, v, r) - trim (the :data:`PLANT_STATES`) and commands
da = (f - f0, alpha - alpha0). The plant for analysis is the design model of
:class:`kbctrl.design.linearize.Linearization` cut to those states and inputs:
x and y do not enter any derivative in still water, and x_br is held.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import control
import numpy as np

from kbctrl.design.linearize import I_ALPHA, I_F, Linearization
from kbctrl.errors import UserError
from kbctrl.model.dynamics import STATE_NAMES
from kbctrl.model.fin import alpha_max
from kbctrl.model.params import VesselParams

PLANT_STATES = ("psi", "u", "v", "r")
PLANT_INPUTS = ("f", "alpha")
REFERENCES = ("u_ref", "psi_ref")
_S_IDX = [STATE_NAMES.index(n) for n in PLANT_STATES]
_A_IDX = [I_F, I_ALPHA]

Signal = float | Callable[[float], float]


@dataclass(frozen=True)
class InputLimits:
    """The box the controllers saturate their commands to (Hz, rad), at the held x_br0 (m)."""

    f_min_hz: float
    f_max_hz: float
    alpha_max_rad: float
    x_br0_m: float

    @classmethod
    def at(cls, params: VesselParams, x_br0_m: float, f_min_hz: float) -> InputLimits:
        """f in [f_min, params.f_max], |alpha| <= alpha_max(x_br0) from kbctrl.model.fin."""
        if not 0 <= f_min_hz < params.f_max_hz:
            raise UserError(f"f_min = {f_min_hz:g} Hz must lie in [0, f_max = {params.f_max_hz:g}) Hz")
        return cls(f_min_hz, params.f_max_hz, float(alpha_max(x_br0_m, params)), x_br0_m)

    def saturate(self, f_hz: float, alpha_rad: float) -> tuple[float, float]:
        return (min(max(f_hz, self.f_min_hz), self.f_max_hz),
                min(max(alpha_rad, -self.alpha_max_rad), self.alpha_max_rad))

    def as_dict(self) -> dict:
        return {"f_min_hz": self.f_min_hz, "f_max_hz": self.f_max_hz,
                "alpha_max_rad": self.alpha_max_rad, "x_br0_m": self.x_br0_m}


def signal(value: Signal) -> Callable[[float], float]:
    """A reference as a function of time t (s): a constant or a callable."""
    if callable(value):
        return value
    v = float(value)
    return lambda t: v


def step_signal(before: float, after: float, t_step_s: float) -> Callable[[float], float]:
    """``before`` until t_step_s, ``after`` from then on."""
    return lambda t: after if t >= t_step_s - 1e-9 else before


def plant(lin: Linearization, design: bool = True) -> control.StateSpace:
    """The design model (``design=False``: the exact Jacobian) cut to states (psi, u, v, r) and inputs
    (f, alpha); outputs are the states."""
    A = (lin.A_design if design else lin.A)[np.ix_(_S_IDX, _S_IDX)]
    B = lin.B[np.ix_(_S_IDX, _A_IDX)]
    return control.ss(A, B, np.eye(len(_S_IDX)), np.zeros((len(_S_IDX), 2)), states=list(PLANT_STATES),
                      inputs=list(PLANT_INPUTS), outputs=list(PLANT_STATES), name="plant")


@dataclass(frozen=True)
class LinearLaw:
    """A linear controller in deviations from the trim (see the module docstring)."""

    Ac: np.ndarray
    Br: np.ndarray
    By: np.ndarray
    Cc: np.ndarray
    Dr: np.ndarray
    Dy: np.ndarray
    states: tuple[str, ...]

    def feedback(self) -> control.StateSpace:
        """K(s) with da = -K(s) dy: the feedback path, for loop transfer functions."""
        return control.ss(self.Ac, self.By, -self.Cc, -self.Dy, inputs=list(PLANT_STATES),
                          outputs=list(PLANT_INPUTS), states=list(self.states))


def closed_loop(plant_ss: control.StateSpace, law: LinearLaw) -> control.StateSpace:
    """Plant and law closed: inputs (u_ref, psi_ref) as deviations; outputs (psi, u, v, r, f, alpha)."""
    Ap, Bp, Cp = plant_ss.A, plant_ss.B, plant_ss.C
    nc = law.Ac.shape[0]
    A = np.block([[Ap + Bp @ law.Dy @ Cp, Bp @ law.Cc], [law.By @ Cp, law.Ac]]) if nc else Ap + Bp @ law.Dy @ Cp
    B = np.vstack([Bp @ law.Dr, law.Br]) if nc else Bp @ law.Dr
    C = np.vstack([np.hstack([Cp, np.zeros((Cp.shape[0], nc))]),
                   np.hstack([law.Dy @ Cp, law.Cc])])
    D = np.vstack([np.zeros((Cp.shape[0], 2)), law.Dr])
    return control.ss(A, B, C, D, inputs=list(REFERENCES), outputs=list(PLANT_STATES) + list(PLANT_INPUTS),
                      states=list(plant_ss.state_labels) + list(law.states), name="closed_loop")


def feedback_poles(plant_ss: control.StateSpace, law: LinearLaw) -> np.ndarray:
    """Eigenvalues (1/s) of the closed loop of the states the loops act on.

    As :func:`closed_loop`, but sway is left out where it feeds back on nothing
    (neither on psi, u, r nor through the law): the paper fidelity at a straight
    trim, where the sway pole is the plant's own (-d_v of the design model, 0 on
    the exact Jacobian) and no controller can move it. Elsewhere (the coupled
    fidelity) every pole of :func:`closed_loop` is returned.
    """
    iv = PLANT_STATES.index("v")
    others = [i for i in range(len(PLANT_STATES)) if i != iv]
    A = np.asarray(plant_ss.A)
    isolated = (np.all(A[others, iv] == 0) and np.all(np.asarray(law.Dy)[:, iv] == 0)
                and np.all(np.asarray(law.By)[:, iv] == 0))
    if not isolated:
        return np.linalg.eigvals(closed_loop(plant_ss, law).A)
    reduced = control.ss(A[np.ix_(others, others)], np.asarray(plant_ss.B)[others],
                         np.asarray(plant_ss.C)[:, others], np.asarray(plant_ss.D),
                         states=[PLANT_STATES[i] for i in others])
    return np.linalg.eigvals(closed_loop(reduced, law).A)


def loop_at_input(plant_ss: control.StateSpace, law: LinearLaw, channel: str) -> control.StateSpace:
    """The loop transfer function broken at actuator ``channel`` ("f" or "alpha"), the other loop closed.

    With the loop gain at the plant input L_in(s) = K(s) G(s) (2 x 2), breaking
    channel i while j stays closed gives L_i = L_ii - L_ij (1 + L_jj)^-1 L_ji
    (negative-feedback convention: the loop is stable with margins read off L_i).
    """
    i = PLANT_INPUTS.index(channel)
    j = 1 - i
    Lin = control.series(plant_ss, law.feedback())
    L_ii, L_ij, L_ji, L_jj = Lin[i, i], Lin[i, j], Lin[j, i], Lin[j, j]
    coupling = L_ij * control.feedback(control.ss([], [], [], [[1.0]]), L_jj) * L_ji
    # Decoupled loops (the paper fidelity at a straight trim): keep L minimal.
    w = np.logspace(-3, 2, 9)
    if np.allclose(np.abs(np.squeeze(coupling(1j * w))), 0.0, atol=1e-14):
        return L_ii
    return L_ii - coupling
