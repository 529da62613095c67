"""Validation: how well a model predicts logged runs ``horizon_s`` ahead, as fit percentages.

For every window start ``tau`` (every ``stride_s``), the state at ``tau`` is estimated
from the measurements of ``[tau, tau + init_s]`` alone, with the model's parameters held;
the model then runs on with the logged inputs, and its prediction of each sample between
``tau + init_s + horizon_s`` and ``tau + init_s + horizon_s + stride_s`` is that sample's
prediction: made from no data later than ``horizon_s`` before it. Per channel (x, y, psi),
as system-identification tools report it::

    fit = 100 (1 - ||y - y_hat|| / ||y - mean(y)||)

over the predicted samples (100: perfect; 0: no better than the mean). The heading is
the logged one unwrapped, its errors wrapped.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from kbctrl.errors import UserError
from kbctrl.identify.fit import CHANNELS, estimate_states
from kbctrl.identify.logs import Log
from kbctrl.identify.shooting import H_MAX_S, make_intervals, predict
from kbctrl.model.dynamics import model_for, param_vector
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams


def _windows(log: Log, horizon_s: float, init_s: float, stride_s: float):
    """(first, last fitted) spans and (first, last, targets) spans of the windows over one log."""
    t = log.t_s
    fits, preds = [], []
    tau = 0.0
    while tau + init_s + horizon_s <= log.duration_s + 1e-9:
        first = int(np.searchsorted(t, tau - 1e-9))
        last_fit = int(np.searchsorted(t, tau + init_s + 1e-9)) - 1
        lo = tau + init_s + horizon_s
        targets = np.flatnonzero((t >= lo - 1e-9) & (t < lo + stride_s - 1e-9))
        tau += stride_s
        if last_fit - first < 3 or not targets.size:
            continue
        fits.append((first, last_fit))
        preds.append((first, int(targets[-1]), targets.tolist()))
    return fits, preds


def fit_percent(y: np.ndarray, y_hat: np.ndarray, log_of: np.ndarray | None = None) -> dict[str, float]:
    """100 (1 - ||y - y_hat|| / ||y - mean(y)||) per channel x, y, psi (means per log when ``log_of`` is given)."""
    err = y_hat - y
    err[:, 2] = ssa(err[:, 2])
    groups = np.zeros(len(y), dtype=int) if log_of is None else np.asarray(log_of)
    dev = np.zeros_like(y)
    for g in np.unique(groups):
        rows = groups == g
        dev[rows] = y[rows] - y[rows].mean(axis=0)
    return {c: float(100 * (1 - np.linalg.norm(err[:, i]) / max(float(np.linalg.norm(dev[:, i])), 1e-300)))
            for i, c in enumerate(CHANNELS)}


def validate_prediction(params: VesselParams, logs: Sequence[Log], fidelity: str = "paper", horizon_s: float = 10.0,
             init_s: float = 3.0, stride_s: float = 0.5, noise: dict[str, float] | None = None,
             h_max_s: float = H_MAX_S) -> dict:
    """The ``horizon_s``-ahead prediction of each log, and its fit percentages.

    Parameters
    ----------
    params : VesselParams
        The model to validate (e.g. ``Identification.params``).
    logs : sequence of Log
        Logs not used in the fit.
    fidelity : {"paper", "coupled"}
    horizon_s : float
        How far ahead of the last data used each prediction is (at least; up to ``+ stride_s``).
    init_s : float
        The data before each window's prediction, from which its initial state is estimated.
    stride_s : float
        Spacing of the windows.
    noise : dict, optional
        Standard deviations of x, y (m) and psi (rad) that weight the state estimate.

    Returns
    -------
    dict
        ``horizon_s``, ``fit_percent`` over all logs ({x, y, psi}), ``logs`` ({name: fit_percent,
        samples}), and ``predictions`` (per log: the predicted samples' t_s, y and y_hat).
    """
    model = model_for(params, fidelity)
    sigma = dict(noise) if noise else {"x": 0.01, "y": 0.01, "psi": np.radians(0.5)}
    spans = [_windows(lg, horizon_s, init_s, stride_s) for lg in logs]
    if not any(fits for fits, _ in spans):
        shortest = min(lg.duration_s for lg in logs)
        raise UserError(f"a validation log must last longer than init + horizon = {init_s + horizon_s:g} s "
                         f"(the shortest lasts {shortest:.3g} s)")
    fit_iv = make_intervals(list(logs), [f for f, _ in spans], h_max_s)
    s0 = estimate_states(model, params, fit_iv, sigma)
    pred_iv = make_intervals(list(logs), [p for _, p in spans], h_max_s)
    pred = predict(model, pred_iv, s0, param_vector(params))
    y = pred_iv.y[pred_iv.obs_sample]
    log_of = pred_iv.log_of[pred_iv.obs_sample]
    out: dict = {"horizon_s": horizon_s, "init_s": init_s, "stride_s": stride_s,
                 "fit_percent": fit_percent(y, pred.y_hat, log_of), "logs": {}, "predictions": []}
    for i, lg in enumerate(logs):
        rows = log_of == i
        if not rows.any():
            continue
        out["logs"][lg.name] = {"fit_percent": fit_percent(y[rows], pred.y_hat[rows]), "samples": int(rows.sum())}
        out["predictions"].append({"name": lg.name, "t_s": pred_iv.t_s[pred_iv.obs_sample[rows]], "y": y[rows],
                                   "y_hat": pred.y_hat[rows]})
    return out
