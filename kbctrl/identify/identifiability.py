"""What the data can and cannot separate: the scaled Jacobian's singular values, in words.

The fit's information matrix, with the shooting intervals' initial states marginalised
(a Schur complement), is taken in log-parameter coordinates, ``d ln p``: its singular
values are the sensitivities of the weighted residuals to relative changes of
parameter combinations, so ``1 / sigma_i`` (times the residuals' scale) is the relative
standard deviation of the i-th combination. A combination is

* **structurally** unidentifiable when its singular value is below ``rtol`` times the
  largest: no data of this kind can separate the parameters it moves (the model sees
  only a product of them), so the fit leaves it where it started;
* **weakly** identified when its relative standard deviation exceeds ``weak_log_std``:
  these data leave it uncertain, other manoeuvres might not.

A structural direction is put into words by the model's own groups: the masses seen
with their added masses, ``m (1 + a_surge)``, ``m (1 + a_sway)``, ``I_z (1 + a_yaw)``,
and the force coefficients over those masses (the paper fidelity's accelerations are
forces over masses). A group is *seen* when it does not change along any unidentifiable
direction.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

# The model's groups: label -> (config keys, value from the config values by key).
_MASSES: dict[str, tuple[tuple[str, ...], Callable[[Mapping[str, float]], float]]] = {
    "m (1 + a_surge)": (("mass", "a_surge"), lambda v: v["mass"] * (1 + v["a_surge"])),
    "m (1 + a_sway)": (("mass", "a_sway"), lambda v: v["mass"] * (1 + v["a_sway"])),
    "I_z (1 + a_yaw)": (("i_z", "a_yaw"), lambda v: v["i_z"] * (1 + v["a_yaw"])),
}
_FORCES = {"C_t": "c_t", "C_D,surge": "c_d_surge", "C_dc": "c_dc", "C_D,fin": "c_d_fin"}


def _ratio(key: str, mass: Callable[[Mapping[str, float]], float]) -> Callable[[Mapping[str, float]], float]:
    def fn(v: Mapping[str, float]) -> float:
        return v[key] / mass(v)
    return fn


def _groups() -> dict[str, tuple[tuple[str, ...], Callable[[Mapping[str, float]], float]]]:
    groups = dict(_MASSES)
    for mass_label, (mass_keys, mass) in _MASSES.items():
        for force_label, key in _FORCES.items():
            groups[f"{force_label} / ({mass_label})"] = ((key, *mass_keys), _ratio(key, mass))
    return groups


GROUPS = _groups()


@dataclass(frozen=True)
class Direction:
    """A combination of the fitted parameters that the data do not pin down."""

    kind: str                      # "structural" or "weak"
    parameters: tuple[str, ...]
    change_percent: dict[str, float]
    """A move along the direction, largest component 1 %: how the parameters change together."""
    seen: tuple[str, ...]
    """The model's groups of these parameters that the data do determine (structural only)."""
    log_std: float | None
    """Relative standard deviation of the combination (weak only)."""
    text: str

    def as_dict(self) -> dict:
        return {"kind": self.kind, "parameters": list(self.parameters), "change_percent": self.change_percent,
                "seen": list(self.seen), "log_std": self.log_std, "text": self.text}


def _names(keys: Sequence[str]) -> str:
    keys = list(keys)
    return keys[0] if len(keys) == 1 else ", ".join(keys[:-1]) + " and " + keys[-1]


def _log_gradient(fn: Callable[[Mapping[str, float]], float], values: Mapping[str, float], keys: Sequence[str],
                  log_scale: Sequence[float], delta: float = 1e-5) -> np.ndarray:
    """d ln G / d(p_i / log_scale_i) over ``keys`` by central differences."""
    grad = np.zeros(len(keys))
    g0 = fn(values)
    for i, (key, s) in enumerate(zip(keys, log_scale)):
        up, down = dict(values), dict(values)
        up[key] += delta * s
        down[key] -= delta * s
        grad[i] = (fn(up) - fn(down)) / (2 * delta * g0)
    return grad


def _components(null: np.ndarray, tol: float) -> list[list[int]]:
    """Groups of parameters linked by the null directions (connected through shared directions)."""
    parent = list(range(null.shape[0]))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i
    involved: set[int] = set()
    for col in null.T:
        members = np.flatnonzero(np.abs(col) > tol * np.abs(col).max())
        involved |= set(members.tolist())
        for m in members[1:]:
            parent[find(int(m))] = find(int(members[0]))
    comps: dict[int, list[int]] = {}
    for i in sorted(involved):
        comps.setdefault(find(i), []).append(i)
    return list(comps.values())


def _change(vec: np.ndarray, keys: Sequence[str]) -> dict[str, float]:
    vec = vec / vec[np.argmax(np.abs(vec))]
    return {k: round(float(x), 4) for k, x in zip(keys, vec) if abs(x) > 1e-3}


def describe(keys: Sequence[str], values: Mapping[str, float], log_scale: Sequence[float], vectors: np.ndarray,
             singular: np.ndarray, structural: np.ndarray, weak: np.ndarray, scale: float) -> list[Direction]:
    """Words for the unidentifiable directions (columns of ``vectors``, log coordinates, marked by the masks)."""
    out: list[Direction] = []
    null = vectors[:, structural]
    if null.size:
        for comp in _components(null, 0.02):
            names = [keys[i] for i in comp]
            sub = null[comp]
            seen: list[str] = []
            span = np.zeros((0, len(keys)))
            for label, (gkeys, fn) in GROUPS.items():
                fitted = [k for k in gkeys if k in keys]
                if len(fitted) < 2 or not set(fitted) <= set(names):
                    continue
                g = _log_gradient(fn, values, keys, log_scale)
                if np.linalg.norm(null.T @ g) > 1e-6 * np.linalg.norm(g):
                    continue
                trial = np.vstack([span, g])
                if np.linalg.matrix_rank(trial, tol=1e-8) > span.shape[0]:
                    span, seen = trial, seen + [label]
            u, _, _ = np.linalg.svd(sub, full_matrices=False)
            change = _change(u[:, 0], names)
            moves = ", ".join(f"{k} {x:+.2f} %" for k, x in change.items())
            if seen:
                what = f"they see only {_names(seen)}"
            else:
                what = f"changing {moves} together leaves every prediction unchanged"
            text = (f"the data cannot separate {_names(names)}: {what}; measure one of them and fix it in the "
                    f"config, or leave one out of --fit")
            if seen:
                text += f" (a move of {moves} changes nothing)"
            out.append(Direction("structural", tuple(names), change, tuple(seen), None, text))
    for i in np.flatnonzero(weak):
        vec = vectors[:, i]
        members = np.flatnonzero(np.abs(vec) > 0.05 * np.abs(vec).max())
        names = [keys[int(m)] for m in members]
        log_std = scale / singular[i] if singular[i] > 0 else math.inf
        change = _change(vec[members], names)
        moves = ", ".join(f"{k} {x:+.2f} %" for k, x in change.items())
        what = f"{names[0]} is" if len(names) == 1 else f"the combination of {_names(names)} ({moves}) is"
        text = (f"{what} only weakly seen in these data: relative standard deviation {100 * log_std:.0f} %; "
                f"log manoeuvres that excite it (python -m kbctrl.identify --design) or fix "
                f"{'it' if len(names) == 1 else 'one of them'}")
        out.append(Direction("weak", tuple(names), change, (), float(log_std), text))
    return out
