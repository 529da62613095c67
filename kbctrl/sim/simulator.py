"""Simulating the Knifebot: fixed-step RK4 from the CasADi model, and CVODES to check it.

A run is not a Python loop over steps: the RK4 step is one compiled Function,
and ``Function.mapaccum`` chains it over all the steps between two input
changes. Inputs come either from a :class:`Schedule` (piecewise constant in
time, one mapaccum call for a whole run) or from a controller, a callable
``controller(t, s) -> a`` with a sample time ``controller.dt_s``: the simulator
calls it at every sample and holds its input in between (zero-order hold).
"""
from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from kbctrl.io import write_csv, write_json
from kbctrl.model.dynamics import (
    INPUT_NAMES,
    NC,
    NP,
    NU,
    NX,
    STATE_NAMES,
    CoupledTerms,
    Model,
    model_for,
    param_vector,
    power_function,
)
from kbctrl.model.integrators import Chunked, rk4, step_chain
from kbctrl.model.params import VesselParams

DT_PAPER_S = 0.01  # the paper's integration step


def plant_step(model: Model, dt_s: float) -> ca.Function:
    """RK4 step of the plant with a current field and a first-order input lag.

    (z[9], a_cmd[3], p, q[N_FIELD + 3]) -> z_next, with z = (s, a_act): the six
    states and the fin's actual input. The actual input moves towards the
    command by the exact discrete first-order lag, a_act += k (a_cmd - a_act),
    k = 1 - exp(-dt / tau) (k = 1: no lag), and is held over the step; the
    current is evaluated at each RK4 stage's position from the field vector.
    """
    from kbctrl.sim.disturbance import N_FIELD, field_expression
    z = ca.SX.sym("z", NX + NU)
    a_cmd = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    q = ca.SX.sym("q", N_FIELD + NU)
    a = z[NX:] + q[N_FIELD:] * (a_cmd - z[NX:])

    def f(x):
        return model.dynamics(x, a, p, field_expression(q[:N_FIELD], x[0], x[1]))
    x_next = rk4(f, z[:NX], dt_s)
    tag = f"{model.key}_{int(round(dt_s * 1e6))}us".replace("-", "_")
    return ca.Function(f"kb_plant_{tag}", [z, a_cmd, p, q], [ca.vertcat(x_next, a)], ["z", "a", "p", "q"], ["z_next"])


class Controller(Protocol):
    """What the simulator needs of a controller."""

    dt_s: float

    def __call__(self, t: float, s: np.ndarray) -> Sequence[float]:
        """The input a = (f, x_br, alpha) to hold from time t, given the state s."""


@dataclass(frozen=True)
class Schedule:
    """Piecewise-constant inputs: ``inputs[i]`` applies from ``times_s[i]`` until the next time."""

    times_s: tuple[float, ...]
    inputs: tuple[tuple[float, float, float], ...]

    def __post_init__(self):
        if len(self.times_s) != len(self.inputs) or not self.times_s:
            raise ValueError("a schedule needs one input per switching time, and at least one")
        if self.times_s[0] != 0 or any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
            raise ValueError("schedule times must start at 0 and increase")

    @classmethod
    def constant(cls, a: Sequence[float]) -> Schedule:
        f, x_br, alpha = (float(x) for x in a)
        return cls((0.0,), ((f, x_br, alpha),))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """The input at each time in ``t`` (shape (len(t), 3))."""
        idx = np.searchsorted(np.asarray(self.times_s), np.asarray(t) + 1e-9, side="right") - 1
        return np.asarray(self.inputs, dtype=float)[idx]


@dataclass
class SimResult:
    """A simulated run. Row k holds the state at ``t_s[k]`` and the input held from there."""

    t_s: np.ndarray
    states: np.ndarray       # (N+1, 6): x, y, psi, u, v, r
    inputs: np.ndarray       # (N+1, 3): f, x_br, alpha (the last row repeats the last input)
    tau: np.ndarray          # (N+1, 3): the fin's F_surge (N), F_sway (N), M_yaw (N m)
    f1_n: np.ndarray         # fore-segment thrust
    f2_n: np.ndarray         # trailing-segment thrust
    power_w: np.ndarray      # electrical power from the robot's measured table
    energy_j: np.ndarray     # cumulative electrical energy
    fidelity: str
    dt_s: float
    integrator: str = "rk4"
    meta: dict = field(default_factory=dict)

    @property
    def final(self) -> dict[str, float]:
        return {name: float(x) for name, x in zip(STATE_NAMES, self.states[-1])}

    def summary(self) -> dict:
        return {
            "fidelity": self.fidelity,
            "integrator": self.integrator,
            "dt_s": self.dt_s,
            "t_end_s": float(self.t_s[-1]),
            "n_steps": int(len(self.t_s) - 1),
            "final": self.final,
            "energy_j": float(self.energy_j[-1]),
            **self.meta,
        }

    def columns(self) -> dict[str, np.ndarray]:
        cols = {"t_s": self.t_s}
        for name, unit, col in zip(STATE_NAMES, ("m", "m", "rad", "m_s", "m_s", "rad_s"), self.states.T):
            cols[f"{name}_{unit}"] = col
        for name, unit, col in zip(INPUT_NAMES, ("hz", "m", "rad"), self.inputs.T):
            cols[f"{name}_{unit}"] = col
        cols.update({"F_surge_N": self.tau[:, 0], "F_sway_N": self.tau[:, 1], "M_yaw_Nm": self.tau[:, 2],
                     "F1_N": self.f1_n, "F2_N": self.f2_n, "power_W": self.power_w, "energy_J": self.energy_j})
        return cols

    def to_csv(self, path: str | Path) -> Path:
        return write_csv(path, self.columns())

    def to_json(self, path: str | Path) -> Path:
        return write_json(path, self.summary())


class Simulator:
    """RK4 at a fixed step (0.01 s by default) on one fidelity of the model.

    Parameters
    ----------
    params : VesselParams
        The plant's parameters (they may differ from a controller's model).
    fidelity : {"paper", "coupled"}
    terms : CoupledTerms, optional
        The coupled fidelity's additions (all on by default).
    dt_s : float
        Integration step in s.
    current : (2,) array_like or CurrentField
        Water current in m/s, world frame: (north, east), or a field that varies in space
        (kbctrl.sim.disturbance.CurrentField). Every fidelity feels it through the velocity relative to the water.
    input_lag_s : (3,) array_like, optional
        Time constants (s) of a first-order lag on f, x_br and alpha; 0 means none.
        The actual inputs are what ``last_inputs`` and the results record.
    """

    def __init__(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None,
                 dt_s: float = DT_PAPER_S, current=(0.0, 0.0), input_lag_s: ArrayLike | None = None):
        from kbctrl.sim.disturbance import CurrentField
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.params = params
        self.model = model_for(params, fidelity, terms)
        self.dt_s = float(dt_s)
        self.p = param_vector(params)
        self.field = current if isinstance(current, CurrentField) else CurrentField.uniform(*current)
        self.current = np.asarray(self.field.a_ne, dtype=float)
        lag = np.zeros(NU) if input_lag_s is None else np.asarray(input_lag_s, dtype=float)
        # Exact discrete lag factor per step; tau = 0 gives 1 (the input acts at once).
        self.lag_factor = np.where(lag > 0, -np.expm1(-self.dt_s / np.where(lag > 0, lag, 1.0)), 1.0)
        self.extended = not self.field.is_uniform or np.any(lag > 0)
        if self.extended:
            self._chain = _plant_chain(self.model, self.dt_s)
            self._q = np.r_[self.field.vector(), self.lag_factor]
        else:
            self._chain = step_chain(self.model, self.dt_s)
        self._forces = _force_map(self.model)
        self._power = power_function(params)
        self.a_act: np.ndarray | None = None
        self.last_inputs: np.ndarray | None = None

    def current_at(self, north_m, east_m) -> np.ndarray:
        return self.field.at(north_m, east_m)

    def advance(self, s: ArrayLike, a: ArrayLike, n_steps: int | None = None) -> np.ndarray:
        """States after each of the steps (shape (n, 6)); ``a`` is (3,) held for n_steps, or (n, 3)."""
        a = np.asarray(a, dtype=float)
        if a.ndim == 1:
            if n_steps is None:
                raise ValueError("n_steps is needed with a single input")
            a = np.broadcast_to(a.reshape(1, NU), (n_steps, NU))
        self._check_inputs(a)
        s = np.asarray(s, dtype=float)
        if not self.extended:
            self.last_inputs = a
            return self._chain(s, np.asfortranarray(a.T), self.p, self.current).T
        a_act = a[0] if self.a_act is None else self.a_act
        z = self._chain(np.r_[s, a_act], np.asfortranarray(a.T), self.p, self._q).T
        self.a_act = z[-1, NX:].copy()
        self.last_inputs = z[:, NX:]
        return z[:, :NX]

    def reset(self, a_act: ArrayLike | None = None) -> None:
        """Set the fin's actual input before a run with input lag (default: the first command)."""
        self.a_act = None if a_act is None else np.asarray(a_act, dtype=float).copy()

    def _check_inputs(self, a: np.ndarray) -> None:
        if not np.all(np.isfinite(a)):
            raise ValueError("inputs must be finite")
        x_br = a[:, 1]
        if np.any(x_br < -1e-12) or np.any(x_br > self.params.l_fin_m + 1e-12):
            raise ValueError(f"x_br must lie in [0, L_fin = {self.params.l_fin_m} m], got "
                             f"[{x_br.min():.4g}, {x_br.max():.4g}]")

    def run(self, s0: ArrayLike, inputs: Schedule | Controller, t_end_s: float,
            stop: Callable[[float, np.ndarray], bool] | None = None) -> SimResult:
        """Simulate from ``s0`` to ``t_end_s`` (or until ``stop(t, s)`` is true at a controller sample)."""
        n = int(round(t_end_s / self.dt_s))
        if n < 1:
            raise ValueError(f"t_end_s must be at least one step ({self.dt_s} s), got {t_end_s}")
        s0 = np.asarray(s0, dtype=float).reshape(NX)
        t = np.arange(n + 1) * self.dt_s
        if isinstance(inputs, Schedule):
            a = inputs.sample(t)
            states = np.vstack([s0, self.advance(s0, a[:-1])])
            applied = self.last_inputs
            assert applied is not None  # set by advance
            a = np.vstack([applied, applied[-1:]])
        else:
            states, a = self._closed_loop(s0, inputs, n, stop)
            t = t[: len(states)]
        return self.result(t, states, a)

    def _closed_loop(self, s0, controller: Controller, n: int, stop):
        n_sub = int(round(controller.dt_s / self.dt_s))
        if n_sub < 1 or abs(n_sub * self.dt_s - controller.dt_s) > 1e-9:
            raise ValueError(f"the controller's sample time {controller.dt_s} s must be a multiple of {self.dt_s} s")
        states = np.empty((n + 1, NX))
        a = np.empty((n + 1, NU))
        states[0] = s0
        k = 0
        while k < n:
            t = k * self.dt_s
            if stop is not None and stop(t, states[k]):
                break
            a_k = np.asarray(controller(t, states[k].copy()), dtype=float).reshape(NU)
            m = min(n_sub, n - k)
            states[k + 1:k + 1 + m] = self.advance(states[k], a_k, m)
            a[k:k + m] = self.last_inputs
            k += m
        a[k] = a[k - 1] if k > 0 else 0.0
        return states[: k + 1], a[: k + 1]

    def result(self, t: np.ndarray, states: np.ndarray, a: np.ndarray, integrator: str = "rk4") -> SimResult:
        """Fin forces, power and energy along a trajectory (vectorised with Function.map)."""
        tau, f1, f2 = self._forces(np.asfortranarray(states.T), np.asfortranarray(a.T), self.p,
                                   np.asfortranarray(self.current_at(states[:, 0], states[:, 1]).T))
        # Inputs are piecewise constant: evaluate the power table once per distinct f.
        f_values, where = np.unique(a[:, 0], return_inverse=True)
        power = np.array([float(self._power(f)) for f in f_values])[where.ravel()]
        energy = np.r_[0.0, np.cumsum(power[:-1] * np.diff(t))]
        return SimResult(t, states, a, tau.T, f1.ravel(), f2.ravel(),
                         power, energy, self.model.fidelity, self.dt_s, integrator)

    def run_cvodes(self, s0: ArrayLike, schedule: Schedule, t_end_s: float,
                   rtol: float = 1e-10, atol: float = 1e-10) -> SimResult:
        """The same run with CVODES (adaptive BDF), sampled on the RK4 grid: a reference to check RK4.

        Covers a uniform current and no input lag (the plain simulator's cases).
        """
        if self.extended:
            raise ValueError("the CVODES reference covers a uniform current and no input lag")
        n = int(round(t_end_s / self.dt_s))
        t = np.arange(n + 1) * self.dt_s
        s_sym = ca.MX.sym("s", NX)
        q = ca.MX.sym("q", NU + NP + NC)
        ode = self.model.dynamics(s_sym, q[:NU], q[NU:NU + NP], q[NU + NP:])
        dae = {"x": s_sym, "p": q, "ode": ode}
        a_all = schedule.sample(t)
        states = [np.asarray(s0, dtype=float)]
        # Integrate each constant-input segment separately, so no step straddles a switch.
        bounds = [int(round(ts / self.dt_s)) for ts in schedule.times_s if ts < t_end_s] + [n]
        for k0, k1 in zip(bounds, bounds[1:]):
            if k1 <= k0:
                continue
            grid = (t[k0 + 1:k1 + 1] - t[k0]).tolist()
            F = ca.integrator("kb_cvodes", "cvodes", dae, 0.0, grid, {"reltol": rtol, "abstol": atol})
            qv = np.r_[a_all[k0], self.p, self.current]
            xf = np.asarray(F(x0=states[-1], p=qv)["xf"])
            states.extend(xf.T)
        return self.result(t, np.array(states), a_all, integrator="cvodes")


@functools.cache
def _plant_chain(model: Model, dt_s: float) -> Chunked:
    return Chunked(plant_step(model, dt_s), sizes=(100, 25, 5), accumulate=True)


@functools.cache
def _force_map(model: Model) -> Chunked:
    return Chunked(model.forces, sizes=(100, 10), accumulate=False)
