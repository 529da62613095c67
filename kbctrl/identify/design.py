"""The experiment designer: an input schedule for the robot that makes the requested coefficients identifiable.

Candidate schedules from :func:`kbctrl.identify.excitation.excitation_schedule` (seeds
``seed``, ``seed + 1``, ...) are run on the simulator with the config's vessel; for each,
the Gauss-Newton covariance of a fit of the requested keys, at the stated noise and
sample rate, predicts the intervals the researcher would get
(:func:`kbctrl.identify.fit.expected_precision`). The schedule whose worst relative
standard deviation is smallest is returned with its predicted intervals, and the room
its path needs. The prediction is at the config's values: it is as good as they are.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kbctrl.identify.excitation import excitation_schedule, simulate_log
from kbctrl.identify.fit import FitSettings, Identification, expected_precision
from kbctrl.io import write_csv, write_json
from kbctrl.model.params import VesselParams
from kbctrl.sim.simulator import Schedule


@dataclass
class ExperimentDesign:
    """A schedule to run on the robot, with the intervals a fit of its log is predicted to give."""

    schedule: Schedule
    duration_s: float
    fidelity: str
    seed: int
    predicted: Identification
    extent_m: float
    """Largest distance of the predicted path from its start (the tank it needs)."""
    scores: dict[int, float]
    """Each candidate's worst relative standard deviation, by seed."""
    rate_hz: float
    noise: dict[str, float]

    def to_csv(self, path: str | Path) -> Path:
        """The schedule: one row per change of input (held until the next row), a last row of zeros at the end."""
        times = np.r_[np.asarray(self.schedule.times_s), self.duration_s]
        inputs = np.vstack([np.asarray(self.schedule.inputs), np.zeros(3)])
        return write_csv(path, {"t_s": times, "f_hz": inputs[:, 0], "x_br_m": inputs[:, 1],
                                "alpha_rad": inputs[:, 2]})

    def report(self) -> dict:
        pred = self.predicted
        return {
            "duration_s": self.duration_s, "fidelity": self.fidelity, "seed": self.seed,
            "segments": len(self.schedule.times_s), "rate_hz": self.rate_hz, "noise": self.noise,
            "extent_m": self.extent_m,
            "predicted": {k: {"value": pred.values[k], "std": pred.std[k],
                              "ci95": None if (ci := pred.ci95[k]) is None else [ci[0], ci[1]]}
                          for k in pred.keys},
            "identifiable": pred.identifiable, "singular_values": pred.singular_values.tolist(),
            "unidentifiable": [d.as_dict() for d in pred.unidentifiable],
            "candidates": {str(k): v for k, v in self.scores.items()},
        }

    def to_json(self, path: str | Path) -> Path:
        return write_json(path, self.report())


def _worst_relative_std(pred: Identification) -> float:
    worst = 0.0
    for k in pred.keys:
        sd = pred.std[k]
        if sd is None:
            return math.inf
        worst = max(worst, sd / max(abs(pred.values[k]), 1e-12))
    return worst


def design_experiment(params: VesselParams, keys: Sequence[str], duration_s: float, fidelity: str = "paper",
                      position_noise_m: float = 0.01, heading_noise_deg: float = 0.5, rate_hz: float = 10.0,
                      candidates: int = 4, seed: int = 0, interval_s: float | None = None) -> ExperimentDesign:
    """An input schedule of ``duration_s`` that makes ``keys`` identifiable, with its predicted intervals.

    Parameters
    ----------
    params : VesselParams
        The vessel the prediction is made for (the config's estimates).
    keys : sequence of str
        The config keys the experiment is to identify.
    duration_s : float
        Length of the run in s.
    fidelity : {"paper", "coupled"}
    position_noise_m, heading_noise_deg : float
        The noise of the robot's position and heading measurements.
    rate_hz : float
        The rate the run will be logged at.
    candidates : int
        How many schedules to compare.
    seed : int
        The first candidate's seed.
    interval_s : float, optional
        The shooting interval of the fit (default: :class:`FitSettings`'s).

    Returns
    -------
    ExperimentDesign
    """
    settings = FitSettings(interval_s=interval_s or FitSettings.interval_s, position_noise_m=position_noise_m,
                           heading_noise_deg=heading_noise_deg)
    best: tuple[float, int, Schedule, Identification, float] | None = None
    scores: dict[int, float] = {}
    for k in range(candidates):
        schedule = excitation_schedule(params, duration_s, seed=seed + k, quantum_s=1.0 / rate_hz)
        log = simulate_log(params, schedule, duration_s, fidelity, rate_hz, 0.0, 0.0, name="design",
                           log_velocity=True)
        pred = expected_precision(params, keys, [log], fidelity, settings)
        score = _worst_relative_std(pred)
        scores[seed + k] = score
        extent = float(np.max(np.hypot(log.y[:, 0], log.y[:, 1])))
        if best is None or score < best[0]:
            best = (score, seed + k, schedule, pred, extent)
    assert best is not None
    _, chosen, schedule, pred, extent = best
    return ExperimentDesign(schedule, float(duration_s), fidelity, chosen, pred, extent, scores, rate_hz,
                            {"x_m": position_noise_m, "y_m": position_noise_m, "psi_deg": heading_noise_deg})
