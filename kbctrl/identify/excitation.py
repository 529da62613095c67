"""Input schedules that excite the model's coefficients, and logs simulated from them.

One generator serves the experiment designer (:func:`kbctrl.identify.design.design_experiment`),
the tests and the benchmark. A schedule cycles through the manoeuvres that separate
the coefficients: steps of f on a straight fin (thrust against surge drag, C_t and
C_D,surge), turns to starboard and to port at several breaking points (the sway force
and yaw moment against cross-flow drag: C_dc and the lever l_te), reversed waves
(f < 0, thrust at the other sign of the relative flow) and short coasts. Levels and
durations are drawn from a seeded generator; switching times fall on a grid of
``quantum_s`` so that a log sampled on that grid holds each input exactly.
"""
from __future__ import annotations

import math

import numpy as np

from kbctrl.identify.logs import Log
from kbctrl.model.fin import alpha_max, ray_positions
from kbctrl.model.params import VesselParams
from kbctrl.sim.simulator import Schedule, Simulator

# The manoeuvres in the order a schedule cycles through them: (kind, turn direction).
_CYCLE = (("straight", 0), ("turn", 1), ("straight", 0), ("turn", -1), ("reverse", 0),
          ("turn", -1), ("coast", 0), ("turn", 1))


def excitation_schedule(params: VesselParams, duration_s: float, seed: int = 0,
                        segment_s: tuple[float, float] = (4.0, 9.0), quantum_s: float = 0.1) -> Schedule:
    """An input schedule of ``duration_s`` that excites thrust, drag, sway and yaw.

    Parameters
    ----------
    params : VesselParams
        The vessel: its f_max, its rays (the breaking points used) and its actuator limit.
    duration_s : float
        Length of the schedule in s.
    seed : int
        Seed of the levels and durations.
    segment_s : (float, float)
        Shortest and longest manoeuvre in s (reversals and coasts last half as long).
    quantum_s : float
        Switching times are multiples of this (a log's sample interval).

    Returns
    -------
    Schedule
        Piecewise-constant (f, x_br, alpha), every turn within x_br |tan alpha| <= h_ref sin(theta_end,max).
    """
    rng = np.random.default_rng(seed)
    rays = ray_positions(params)
    # Breaking points from short to long segments (2 to 9 rays behind the break).
    breaks = rays[[1, 3, 5, 8]] if len(rays) > 8 else rays[: max(1, len(rays) // 2)]
    f_top = params.f_max_hz
    f_levels = np.array([x for x in (1.0, 1.5, 2.0, 2.5, 3.0) if x <= f_top + 1e-9] or [f_top])
    times, inputs = [], []
    t, k, turn = 0.0, 0, 0
    while t < duration_s - 1e-9:
        kind, side = _CYCLE[k % len(_CYCLE)]
        k += 1
        lo, hi = segment_s if kind in ("straight", "turn") else (segment_s[0] / 2, segment_s[1] / 2)
        length = max(quantum_s, round(rng.uniform(lo, hi) / quantum_s) * quantum_s)
        if kind == "straight":
            a = (float(rng.choice(f_levels)), 0.0, 0.0)
        elif kind == "turn":
            x_br = float(breaks[turn % len(breaks)])
            turn += 1
            a = (float(rng.choice(f_levels[f_levels >= 1.5] if np.any(f_levels >= 1.5) else f_levels)), x_br,
                 side * float(rng.uniform(0.6, 1.0)) * float(alpha_max(x_br, params)))
        elif kind == "reverse":
            a = (-float(rng.uniform(1.0, min(2.0, f_top))), 0.0, 0.0)
        else:
            a = (0.0, 0.0, 0.0)
        times.append(round(t / quantum_s) * quantum_s)
        inputs.append(a)
        t += length
    return Schedule(tuple(times), tuple(inputs))


def simulate_log(params: VesselParams, schedule: Schedule, duration_s: float, fidelity: str = "paper",
                 rate_hz: float = 10.0, position_noise_m: float = 0.01, heading_noise_deg: float = 0.5,
                 seed: int = 0, name: str = "simulated", jitter: float = 0.0,
                 log_velocity: bool = False) -> Log:
    """A log of the schedule run on the simulator (RK4 at 0.01 s), sampled and measured with white noise.

    ``jitter`` (a fraction of the sample interval) moves the sample times at random, for
    logs that are not uniform; the samples nearest the schedule's switching times stay on
    them, so the logged inputs, held between samples, are the inputs that were applied.
    ``log_velocity`` adds the true u, v, r (without noise).
    """
    sim = Simulator(params, fidelity=fidelity)
    run = sim.run(np.zeros(6), schedule, duration_s)
    rng = np.random.default_rng(seed)
    n = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    if jitter > 0:
        t[1:-1] += rng.uniform(-jitter / 2, jitter / 2, n - 2) / rate_hz
        t = np.round(t / sim.dt_s) * sim.dt_s
        for ts in schedule.times_s[1:]:
            t[np.argmin(np.abs(t - ts))] = ts
        t = np.unique(t)
        n = len(t)
    k = np.clip(np.round(t / sim.dt_s).astype(int), 0, len(run.t_s) - 1)
    states = run.states[k]
    y = states[:, :3].copy()
    y[:, :2] += position_noise_m * rng.standard_normal((n, 2))
    y[:, 2] += math.radians(heading_noise_deg) * rng.standard_normal(n)
    return Log(name, run.t_s[k], y, run.inputs[k], states[:, 3:].copy() if log_velocity else None)
