"""Multiple shooting over logged runs: the model's predictions and their exact sensitivities.

A log is cut into shooting intervals of a few seconds. Each interval starts from its own
state ``s_j`` (six unknowns, estimated with the parameters) and is integrated sample to
sample by the one model's RK4 (:func:`kbctrl.model.integrators.rk4`) with the logged
input held, in sub-steps of at most ``h_max_s``. The prediction of sample k in interval j
is ``y_k = (x, y, psi)`` of that state; its derivatives with respect to ``s_j`` and to the
parameter vector ``p`` come from CasADi's exact Jacobian of one RK4 step,
``s+ = F(s, a, p, h)``, chained along the interval::

    dS+/ds_j = A dS/ds_j,      dS+/dp = A dS/dp + B,      A = dF/ds,  B = dF/dp

All intervals advance in lockstep, one compiled call per sub-step for all of them
(intervals shorter than the longest are padded with steps of length 0, which RK4 leaves
unchanged). Intervals are not tied to each other: a model error or a disturbance cannot
grow beyond one interval, so a directionally unstable vessel (the coupled fidelity) is
fitted as well as a stable one.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbctrl.identify.logs import Log
from kbctrl.model.dynamics import NC, NP, NU, NX, Model
from kbctrl.model.integrators import Chunked, rk4

H_MAX_S = 0.05  # RK4 sub-step: the fastest pole is about 1.5 1/s, so h lambda < 0.08


@functools.cache
def step_function(model: Model, jacobian: bool) -> Chunked:
    """One RK4 step of length h, mapped over columns: (s, a, p, h) -> s+ [, vec(dF/ds), vec(dF/dp)]."""
    s = ca.SX.sym("s", NX)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    h = ca.SX.sym("h", 1)
    still_water = ca.DM.zeros(NC)
    s_next = rk4(lambda x: model.dynamics(x, a, p, still_water), s, h)  # type: ignore[arg-type]  # a symbolic h
    outs = [s_next]
    if jacobian:
        outs += [ca.densify(ca.reshape(ca.jacobian(s_next, s), NX * NX, 1)),
                 ca.densify(ca.reshape(ca.jacobian(s_next, p), NX * NP, 1))]
    name = f"kb_id_step{'_jac' if jacobian else ''}_{model.key}".replace("-", "_")
    fn = ca.Function(name, [s, a, p, h], outs)
    return Chunked(fn, sizes=(100, 10), accumulate=False)


@dataclass(frozen=True)
class Intervals:
    """Shooting intervals over the samples of some logs, padded to a common number of sub-steps.

    ``h`` and ``a`` (N, L) and (N, L, 3) are each interval's sub-step lengths and held
    inputs. An observation is one sample predicted by one interval (intervals may overlap,
    as the validation's windows do): ``obs_sample`` and ``obs_interval`` name them,
    ``ends[j, l]`` is the observation that sub-step l of interval j ends on (or -1), and
    ``node_obs[j]`` the observation of interval j's first sample (or -1). ``node`` is each
    interval's first sample.
    """

    h: np.ndarray
    a: np.ndarray
    ends: np.ndarray
    node: np.ndarray
    node_obs: np.ndarray
    obs_sample: np.ndarray
    obs_interval: np.ndarray
    y: np.ndarray             # (M, 3) measured x, y, psi of all samples
    t_s: np.ndarray           # (M,) each sample's time within its log
    log_of: np.ndarray        # (M,) each sample's log
    velocity: np.ndarray      # (M, 3) logged u, v, r, NaN where not logged

    @property
    def n(self) -> int:
        return len(self.node)

    @property
    def n_obs(self) -> int:
        return len(self.obs_sample)


def stack_logs(logs: Sequence[Log]) -> tuple[np.ndarray, ...]:
    """All samples of the logs end to end: y, t_s, inputs, log index, velocity (NaN where not logged)."""
    if not logs:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros((0, 3))
    y = np.vstack([lg.y for lg in logs])
    t = np.concatenate([lg.t_s for lg in logs])
    a = np.vstack([lg.inputs for lg in logs])
    which = np.concatenate([np.full(lg.n, i) for i, lg in enumerate(logs)])
    vel = np.vstack([lg.velocity if lg.velocity is not None else np.full((lg.n, 3), np.nan) for lg in logs])
    return y, t, a, which, vel


Span = tuple[int, int] | tuple[int, int, Sequence[int]]


def make_intervals(logs: Sequence[Log], spans: Sequence[Sequence[Span]], h_max_s: float = H_MAX_S) -> Intervals:
    """Intervals from (first, last[, observed]) sample indices within each log.

    The interval integrates from sample ``first`` to sample ``last``; it observes the
    samples ``observed`` (indices within the log, default all of first..last).
    """
    y, t, a, which, vel = stack_logs(logs)
    offsets = np.cumsum([0] + [lg.n for lg in logs])
    steps: list[list[tuple[float, int, int]]] = []   # per interval: (h, global input row, observation or -1)
    node: list[int] = []
    node_obs: list[int] = []
    obs_sample: list[int] = []
    obs_interval: list[int] = []
    for i, log_spans in enumerate(spans):
        for span in log_spans:
            first, last = span[0], span[1]
            seen = set(range(first, last + 1)) if len(span) == 2 else set(span[2])
            j = len(node)

            def observe(k: int, j: int = j, i: int = i) -> int:
                obs_sample.append(offsets[i] + k)
                obs_interval.append(j)
                return len(obs_sample) - 1
            node.append(offsets[i] + first)
            node_obs.append(observe(first) if first in seen else -1)
            seq = []
            for k in range(first, last):
                dt = t[offsets[i] + k + 1] - t[offsets[i] + k]
                n_sub = max(1, math.ceil(dt / h_max_s - 1e-9))
                for _ in range(n_sub - 1):
                    seq.append((dt / n_sub, offsets[i] + k, -1))
                seq.append((dt / n_sub, offsets[i] + k, observe(k + 1) if k + 1 in seen else -1))
            steps.append(seq)
    n, length = len(steps), max((len(s) for s in steps), default=0)
    h = np.zeros((n, length))
    rows = np.zeros((n, length), dtype=int)
    ends = np.full((n, length), -1)
    for j, seq in enumerate(steps):
        if seq:
            hh, rr, ee = zip(*seq)
            h[j, :len(seq)], rows[j, :len(seq)], ends[j, :len(seq)] = hh, rr, ee
    return Intervals(h, a[rows], ends, np.asarray(node, dtype=int), np.asarray(node_obs, dtype=int),
                     np.asarray(obs_sample, dtype=int), np.asarray(obs_interval, dtype=int), y, t, which, vel)


def split_evenly(log: Log, interval_s: float) -> list[Span]:
    """(first, last) sample spans of about ``interval_s`` each that cover the log, each sample in one span."""
    n_int = max(1, int(round(log.duration_s / interval_s)))
    starts = np.unique(np.searchsorted(log.t_s, np.linspace(0.0, log.duration_s, n_int + 1)[:-1] - 1e-9))
    lasts = np.r_[starts[1:] - 1, log.n - 1]
    return [(int(b0), int(b1)) for b0, b1 in zip(starts, lasts) if b1 > b0]


@dataclass
class Prediction:
    """The model's prediction of every observation and, with ``jacobian``, its derivatives.

    ``y_hat`` (n_obs, 3) is (x, y, psi); ``d_s`` (n_obs, 3, 6) its derivative with respect to
    the observing interval's initial state, ``d_p`` (n_obs, 3, NP) with respect to the
    parameter vector. ``end`` (N, 6) is each interval's last state.
    """

    y_hat: np.ndarray
    end: np.ndarray
    d_s: np.ndarray | None = None
    d_p: np.ndarray | None = None


def predict(model: Model, iv: Intervals, s0: np.ndarray, p: np.ndarray, jacobian: bool = False) -> Prediction:
    """Integrate every interval from its initial state ``s0`` (N, 6) with the parameter vector ``p``."""
    y_hat = np.full((iv.n_obs, 3), np.nan)
    s = np.array(s0, dtype=float).reshape(iv.n, NX)
    at_node = iv.node_obs >= 0
    y_hat[iv.node_obs[at_node]] = s[at_node, :3]
    if jacobian:
        d_s = np.zeros((iv.n_obs, 3, NX))
        d_p = np.zeros((iv.n_obs, 3, NP))
        d_s[iv.node_obs[at_node], :, :3] = np.eye(3)
        ds = np.broadcast_to(np.eye(NX), (iv.n, NX, NX)).copy()
        dp = np.zeros((iv.n, NX, NP))
    fn = step_function(model, jacobian)
    p = np.asarray(p, dtype=float)
    for col in range(iv.h.shape[1]):
        act = np.flatnonzero(iv.h[:, col] > 0)
        if act.size == 0:
            continue
        out = fn(np.asfortranarray(s[act].T), np.asfortranarray(iv.a[act, col].T), p,
                 np.asfortranarray(iv.h[act, col][None, :]))
        s[act] = out[0].T
        if jacobian:
            A = out[1].reshape(NX, NX, -1, order="F").transpose(2, 0, 1)
            B = out[2].reshape(NX, NP, -1, order="F").transpose(2, 0, 1)
            ds[act] = A @ ds[act]
            dp[act] = A @ dp[act] + B
        done = iv.ends[act, col]
        hit = done >= 0
        if hit.any():
            rows, obs = act[hit], done[hit]
            y_hat[obs] = s[rows, :3]
            if jacobian:
                d_s[obs] = ds[rows, :3]
                d_p[obs] = dp[rows, :3]
    if not jacobian:
        return Prediction(y_hat, s)
    return Prediction(y_hat, s, d_s, d_p)


def initial_states(iv: Intervals, half_window_s: float = 0.5) -> np.ndarray:
    """A first guess of each interval's initial state from its samples.

    Position and heading as measured; u, v, r as logged, else from a local quadratic fit of
    x, y and psi over +-``half_window_s``, the velocity over ground turned into the body frame.
    """
    s0 = np.zeros((iv.n, NX))
    for j, k in enumerate(iv.node):
        same = np.flatnonzero((iv.log_of == iv.log_of[k]) & (np.abs(iv.t_s - iv.t_s[k]) <= half_window_s))
        s0[j, :3] = iv.y[k]
        if np.all(np.isfinite(iv.velocity[k])):
            s0[j, 3:] = iv.velocity[k]
            continue
        tt = iv.t_s[same] - iv.t_s[k]
        deg = 2 if len(same) >= 4 else 1
        rates = [np.polyfit(tt, iv.y[same, c], deg)[-2] if len(same) >= 2 else 0.0 for c in range(3)]
        psi = iv.y[k, 2]
        s0[j, 3] = rates[0] * math.cos(psi) + rates[1] * math.sin(psi)
        s0[j, 4] = -rates[0] * math.sin(psi) + rates[1] * math.cos(psi)
        s0[j, 5] = rates[2]
    return s0
