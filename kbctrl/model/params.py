"""The vessel's parameters: a frozen dataclass, loaded and checked once from YAML.

``configs/knifebot.yaml`` holds every parameter of the model (docs/model.md) as
``key: {value, unit, source}``. :func:`load_params` checks each entry (known key,
stated unit, finite number within its range) and the few relations between them,
and returns :class:`VesselParams` with SI units in the field names. Inner code
trusts these values.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kbctrl.errors import ConfigError
from kbctrl.model.config import check_keys, number, number_list, read_yaml
from kbctrl.resources import shipped

DEFAULT_CONFIG = shipped("knifebot.yaml")


@dataclass(frozen=True)
class CoefficientTable:
    """A measured coefficient against one variable, for a smooth (PCHIP) interpolation.

    ``x`` is V_wave / L_fin for C_t and log10(Re) for C_D,surge (Re = |u| L_hull / nu);
    ``nominal`` is the config's constant ``value``, by which the model divides
    the parameter vector's value to scale the table.
    """

    x: tuple[float, ...]
    y: tuple[float, ...]
    nominal: float
    nu_m2_s: float = 1.0e-6
    source: str = ""


@dataclass(frozen=True)
class VesselParams:
    """Knifebot parameters in SI units (angles in radians)."""

    l_hull_m: float
    w_hull_m: float
    h_hull_m: float
    l_fin_m: float
    h_fin_m: float
    n_rays: int
    l_te_m: float
    h_ref_m: float
    theta_rad: float
    """Ray amplitude of the travelling wave."""
    wavelength_m: float
    f_max_hz: float
    theta_end_max_rad: float
    """Largest mean deflection of the last ray (the x_br-alpha coupling)."""
    rho_kg_m3: float
    c_t: float
    c_d_surge: float
    c_dc: float
    c_d_fin: float
    m_kg: float
    i_z_kg_m2: float
    a_surge: float
    a_sway: float
    a_yaw: float
    k_munk: float
    """Coupled fidelity: the Munk moment's viscous reduction factor."""
    k_lift: float
    """Coupled fidelity: the fin's lift relative to slender-body theory."""
    power_f_hz: tuple[float, ...]
    power_wavelength_m: tuple[float, ...]
    power_w: tuple[tuple[float, ...], ...]
    source: str = "<defaults>"
    c_t_table: CoefficientTable | None = None
    """C_t against V_wave / L_fin (paper Fig. 4); None: the constant c_t."""
    c_d_surge_table: CoefficientTable | None = None
    """C_D,surge against log10(Re) (paper Fig. 3); None: the constant c_d_surge."""

    def replace(self, **changes) -> VesselParams:
        """A copy with some fields changed (e.g. a perturbed plant)."""
        return dataclasses.replace(self, **changes)

    @property
    def ray_spacing_m(self) -> float:
        return self.l_fin_m / (self.n_rays - 1)

    @property
    def coupling_limit_m(self) -> float:
        """h_ref sin(theta_end,max): the bound on x_br |tan alpha| (docs/model.md, The fin)."""
        return self.h_ref_m * math.sin(self.theta_end_max_rad)

    def power_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """Electrical power against |f| at the configured wavelength, with (0 Hz, 0 W) first."""
        lam = np.asarray(self.power_wavelength_m)
        table = np.asarray(self.power_w)
        if lam.size == 1:
            row = table[0]
        else:
            row = np.array([np.interp(self.wavelength_m, lam, table[:, j]) for j in range(table.shape[1])])
        return np.r_[0.0, self.power_f_hz], np.r_[0.0, row]


# YAML key -> (dataclass field, unit, kind); kind says what the value must be.
_SCALARS: dict[str, tuple[str, str, str]] = {
    "l_hull": ("l_hull_m", "m", "positive"),
    "w_hull": ("w_hull_m", "m", "positive"),
    "h_hull": ("h_hull_m", "m", "positive"),
    "l_fin": ("l_fin_m", "m", "positive"),
    "h_fin": ("h_fin_m", "m", "positive"),
    "n_rays": ("n_rays", "count", "rays"),
    "l_te": ("l_te_m", "m", "positive"),
    "h_ref": ("h_ref_m", "m", "positive"),
    "theta": ("theta_rad", "deg", "angle"),
    "wavelength": ("wavelength_m", "m", "positive"),
    "f_max": ("f_max_hz", "Hz", "positive"),
    "theta_end_max": ("theta_end_max_rad", "deg", "angle"),
    "rho": ("rho_kg_m3", "kg/m^3", "positive"),
    "c_t": ("c_t", "-", "positive"),
    "c_d_surge": ("c_d_surge", "-", "positive"),
    "c_dc": ("c_dc", "-", "positive"),
    "c_d_fin": ("c_d_fin", "-", "positive"),
    "mass": ("m_kg", "kg", "positive"),
    "i_z": ("i_z_kg_m2", "kg m^2", "positive"),
    # Zero added mass is a legitimate modelling choice, so >= 0 here.
    "a_surge": ("a_surge", "-", "nonneg"),
    "a_sway": ("a_sway", "-", "nonneg"),
    "a_yaw": ("a_yaw", "-", "nonneg"),
    # Coupled fidelity only: a factor of 0 removes the Munk moment or the fin's lift.
    "k_munk": ("k_munk", "-", "nonneg"),
    "k_lift": ("k_lift", "-", "nonneg"),
}
# Coefficients that may carry a measured table: YAML key -> (x column, y column).
_TABLES: dict[str, tuple[str, str]] = {"c_t": ("v_wave_per_l_fin", "c_t"), "c_d_surge": ("re", "c_d")}


def _scalar(entry, key: str, unit: str, kind: str, where: str) -> float:
    at = f"{where}: '{key}'"
    if not isinstance(entry, dict):
        raise ConfigError(f"{at}: expected a mapping {{value, unit, source}}, got {entry!r}")
    check_keys(entry, at, required=("value", "unit"), optional=("source", "table") if key in _TABLES else ("source",))
    if entry["unit"] != unit:
        raise ConfigError(f"{at}: unit must be '{unit}', got {entry['unit']!r}")
    value = entry["value"]
    if kind == "angle":
        deg = number(value, f"{at} value", lo=0.0, hi=90.0, open_interval=True)
        return math.radians(deg)
    if kind == "rays":
        n = number(value, f"{at} value", integer=True)
        if n < 2:
            raise ConfigError(f"{at} value: expected at least 2 rays, got {value!r}")
        return int(n)
    return number(value, f"{at} value", positive=(kind == "positive"), nonneg=(kind == "nonneg"))


def _table(entry, key: str, where: str) -> CoefficientTable | None:
    """The optional measured table of a coefficient entry."""
    table = entry.get("table") if isinstance(entry, dict) else None
    if table is None:
        return None
    at = f"{where}: '{key}' table"
    x_name, y_name = _TABLES[key]
    if not isinstance(table, dict):
        raise ConfigError(f"{at}: expected a mapping with '{x_name}' and '{y_name}', got {table!r}")
    optional = ("source", "nu_m2_s") if key == "c_d_surge" else ("source",)
    check_keys(table, at, required=(x_name, y_name), optional=optional)
    x = number_list(table[x_name], f"{at} {x_name}", positive=True)
    y = number_list(table[y_name], f"{at} {y_name}", positive=True)
    if len(x) != len(y) or len(x) < 2:
        raise ConfigError(f"{at}: '{x_name}' and '{y_name}' need the same length, at least 2 "
                          f"(got {len(x)} and {len(y)})")
    if any(b <= a for a, b in zip(x, x[1:])):
        raise ConfigError(f"{at}: '{x_name}' must be strictly increasing")
    nu = number(table.get("nu_m2_s", 1.0e-6), f"{at} nu_m2_s", positive=True)
    if key == "c_d_surge":
        x = [math.log10(v) for v in x]
    return CoefficientTable(tuple(x), tuple(y), float(entry["value"]), nu, str(table.get("source", "")))


def _power(entry, where: str) -> dict:
    at = f"{where}: 'power'"
    if not isinstance(entry, dict):
        raise ConfigError(f"{at}: expected a mapping with f_hz, wavelength_m and power_w, got {entry!r}")
    check_keys(entry, at, required=("unit", "f_hz", "wavelength_m", "power_w"), optional=("source",))
    if entry["unit"] != "W":
        raise ConfigError(f"{at}: unit must be 'W', got {entry['unit']!r}")
    f = number_list(entry["f_hz"], f"{at} f_hz", positive=True)
    lam = number_list(entry["wavelength_m"], f"{at} wavelength_m", positive=True)
    if any(b <= a for a, b in zip(f, f[1:])) or any(b <= a for a, b in zip(lam, lam[1:])):
        raise ConfigError(f"{at}: f_hz and wavelength_m must be strictly increasing")
    rows = entry["power_w"]
    if not isinstance(rows, list) or len(rows) != len(lam):
        raise ConfigError(f"{at} power_w: expected {len(lam)} rows (one per wavelength), got {rows!r}")
    table = []
    for i, row in enumerate(rows):
        vals = number_list(row, f"{at} power_w[{i}]", nonneg=True)
        if len(vals) != len(f):
            raise ConfigError(f"{at} power_w[{i}]: expected {len(f)} values (one per f_hz), got {len(vals)}")
        table.append(tuple(vals))
    return {"power_f_hz": tuple(f), "power_wavelength_m": tuple(lam), "power_w": tuple(table)}


def params_from_dict(data: dict, where: str = "<config>") -> VesselParams:
    """Check a parsed config mapping and build :class:`VesselParams`."""
    check_keys(data, where, required=list(_SCALARS) + ["power"])
    fields: dict[str, Any] = {field: _scalar(data[key], key, unit, kind, where)
              for key, (field, unit, kind) in _SCALARS.items()}
    fields.update(_power(data["power"], where))
    fields.update({f"{key}_table": _table(data[key], key, where) for key in _TABLES})
    p = VesselParams(**fields, source=where)
    # Relations between entries: the fin sits on the hull, on the centreline.
    if p.l_fin_m > p.l_hull_m:
        raise ConfigError(f"{where}: 'l_fin' ({p.l_fin_m} m) must not exceed 'l_hull' ({p.l_hull_m} m)")
    if not (p.l_fin_m / 2 - 1e-12 <= p.l_te_m <= p.l_hull_m / 2 + 1e-12):
        raise ConfigError(f"{where}: 'l_te' ({p.l_te_m} m) must lie between l_fin/2 and l_hull/2 "
                          f"(the fin's trailing edge is on the hull, behind midship)")
    if p.h_ref_m > p.h_fin_m:
        raise ConfigError(f"{where}: 'h_ref' ({p.h_ref_m} m) must not exceed 'h_fin' ({p.h_fin_m} m)")
    return p


def load_params(path: str | Path | None = None) -> VesselParams:
    """Load and check a vessel config.

    Parameters
    ----------
    path : path, optional
        A YAML file of ``key: {value, unit, source}`` entries; default the shipped knifebot.yaml.

    Returns
    -------
    VesselParams
        Frozen, SI units in the field names (angles in radians).

    Raises
    ------
    ConfigError
        One line naming the file, the entry, the value and what was expected.
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    return params_from_dict(read_yaml(path), where=str(path))
