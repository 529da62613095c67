"""The fitted vessel as a config file that every command takes as ``--config``.

The starting config is copied entry by entry; each fitted entry gets the fitted value and
a ``source`` that says it was fitted, by which fidelity, from which data, with its 95 %
interval and the value it replaced. A coefficient that carries a measured table keeps the
table's shape, scaled by the fit (the model scales a table by the parameter over the
entry's value, so the table's points are multiplied by fitted / starting value and the
value set to the fitted one: the same model).
"""
from __future__ import annotations

import time
from pathlib import Path

import yaml

from kbctrl.identify.fit import Identification
from kbctrl.io import atomic_write_text
from kbctrl.model.config import read_yaml
from kbctrl.model.params import params_from_dict

_TABLE_COLUMN = {"c_t": "c_t", "c_d_surge": "c_d"}


def _source(result: Identification, key: str, old_source: str) -> str:
    data = ", ".join(result.logs + result.bench)
    ci = result.ci95[key]
    interval = (f"95 % interval {ci[0]:.5g} to {ci[1]:.5g}" if ci is not None
                else "no interval: the data cannot separate it (see the report's unidentifiable)")
    return (f"fitted by kbctrl.identify ({result.fidelity} fidelity, {time.strftime('%Y-%m-%d')}) from {data}: "
            f"{result.values[key]:.6g}, {interval}; was {result.initial[key]:.6g} ({old_source})")


def fitted_config(result: Identification, config_path: str | Path) -> dict:
    """The config mapping of ``config_path`` with the fitted values, checked by :func:`params_from_dict`."""
    data = read_yaml(config_path)
    for key in result.keys:
        entry = dict(data[key])
        old, new = float(entry["value"]), float(f"{result.values[key]:.10g}")
        if "table" in entry and key in _TABLE_COLUMN:
            table = dict(entry["table"])
            column = _TABLE_COLUMN[key]
            table[column] = [float(f"{y * new / old:.10g}") for y in table[column]]
            entry["table"] = table
        entry["value"] = new
        entry["source"] = _source(result, key, str(entry.get("source", "")))
        data[key] = entry
    params_from_dict(data, where="the fitted config")
    return data


def write_fitted_config(result: Identification, config_path: str | Path, path: str | Path) -> Path:
    """Write the fitted vessel config (YAML) to ``path``; it loads with :func:`kbctrl.model.params.load_params`."""
    data = fitted_config(result, config_path)
    header = (f"# The Knifebot fitted by kbctrl.identify from {', '.join(result.logs + result.bench)}\n"
              f"# ({result.fidelity} fidelity; fitted: {', '.join(result.keys)}; the other entries are those of\n"
              f"# {config_path}). Each fitted entry's source gives its 95 % interval.\n")
    return atomic_write_text(path, header + yaml.safe_dump(data, sort_keys=False, width=1000))
