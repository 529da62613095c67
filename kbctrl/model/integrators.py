"""Integrators of the model: the one classical RK4, and compiled chains of steps.

Every consumer integrates through :func:`rk4`: the simulator (also with a current
field and input lag), the steady-state solver's pseudo-transient run, the MPC's
multiple shooting and the estimator's prediction. :class:`Chunked` runs a step
Function over many columns in a few compiled chunk sizes (C code, cached on disk).
"""
from __future__ import annotations

import functools
from collections.abc import Callable

import casadi as ca
import numpy as np

from kbctrl.model.codegen import Native
from kbctrl.model.dynamics import NC, NP, NU, NX, Model


def rk4(f: Callable, x, h: float, n_sub: int = 1):
    """``n_sub`` classical RK4 steps of ``x' = f(x)`` over ``h`` (symbolic or numeric ``x``)."""
    dt = h / n_sub
    for _ in range(n_sub):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rk4_step(model: Model, dt_s: float, n_sub: int = 1) -> ca.Function:
    """One step of length ``dt_s`` made of ``n_sub`` classical RK4 steps: (s, a, p, c) -> s_next."""
    s = ca.SX.sym("s", NX)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    c = ca.SX.sym("c", NC)
    x = rk4(lambda x: model.dynamics(x, a, p, c), s, dt_s, n_sub)
    tag = f"{model.key}_{int(round(dt_s * 1e6))}us_{n_sub}".replace("-", "_")
    return ca.Function(f"kb_rk4_{tag}", [s, a, p, c], [x], ["s", "a", "p", "c"], ["s_next"])


class Chunked:
    """A Function of (s, a, p, c) over many columns of (s, a), in compiled chunks.

    ``accumulate=True`` chains a step Function (each column's output is the next
    column's state, as in Function.mapaccum); otherwise every column is mapped
    independently (Function.map). A run of any length is cut greedily into the
    compiled chunk sizes, so the compiled code has a few fixed sizes.
    """

    def __init__(self, fn: ca.Function, sizes: tuple[int, ...], accumulate: bool):
        self.accumulate = accumulate
        self.rows_out = [fn.size1_out(i) for i in range(fn.n_out())]
        self.chunks = [(n, Native(self._wrap(fn, n))) for n in sorted(set(sizes) | {1}, reverse=True)]

    def _wrap(self, fn: ca.Function, n: int) -> ca.Function:
        # Chains carry one state and share p and c; maps take a state and a current per column.
        s = ca.MX.sym("s", fn.size1_in(0), 1 if self.accumulate else n)
        a = ca.MX.sym("a", fn.size1_in(1), n)
        p = ca.MX.sym("p", fn.size1_in(2))
        c = ca.MX.sym("c", fn.size1_in(3), 1 if self.accumulate else n)
        mapped = fn.mapaccum(n) if self.accumulate else fn.map(n)
        res = mapped(s, a, ca.repmat(p, 1, n), ca.repmat(c, 1, n) if self.accumulate else c)
        out = list(res) if isinstance(res, (list, tuple)) else [res]
        return ca.Function(f"{fn.name()}_x{n}{'acc' if self.accumulate else 'map'}", [s, a, p, c], out)

    def __call__(self, s: np.ndarray, a: np.ndarray, p: np.ndarray, c: np.ndarray):
        n = a.shape[1]
        outs = [np.empty((rows, n), order="F") for rows in self.rows_out]
        k = 0
        state = s
        while k < n:
            m, fn = next((m, fn) for m, fn in self.chunks if m <= n - k)
            s_in = state if self.accumulate else s[:, k:k + m]
            res = fn(s_in, a[:, k:k + m], p, c if self.accumulate else c[:, k:k + m])
            for o, r in zip(outs, res):
                o[:, k:k + m] = r
            if self.accumulate:
                state = res[0][:, -1]
            k += m
        return outs[0] if self.accumulate else outs


@functools.cache
def step_chain(model: Model, dt_s: float) -> Chunked:
    """The compiled RK4 chain of ``model`` at ``dt_s``: (s0, a[:, k], p, c) -> states after each step."""
    return Chunked(rk4_step(model, dt_s), sizes=(100, 25, 5), accumulate=True)
