"""Logged runs and bench measurements, read and checked once at the edge.

A log is a CSV file with a header, in the columns of the simulator's own
``trajectory.csv`` (:meth:`kbctrl.sim.simulator.SimResult.to_csv`): ``t_s``, ``x_m``,
``y_m`` (NED position), ``psi_rad`` (heading), ``f_hz``, ``x_br_m`` and ``alpha_rad``
(the commanded inputs) are required; ``u_m_s``, ``v_m_s`` and ``r_rad_s`` are read when
present (they start the fit, they are not fitted); other columns are ignored. Samples need
not be uniform in time: the input of row k is taken as held until row k + 1. A heading
logged wrapped (an IMU's -180..180 deg) is unwrapped on reading.

Bench data: a towing-tank file (``speed_m_s``, ``force_n``: the drag the tow holds at
each speed, the paper's Fig. 3 experiment) and a thrust-stand file (``f_hz``,
``wavelength_m``, ``speed_m_s``, ``force_n``: the net surge force on the held vessel,
the paper's Fig. 4 experiment at speed 0).

Every mistake (a missing column, a time that does not increase, a NaN, a log too short
to fit) is one line naming the file, the row or the column.
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kbctrl.errors import UserError
from kbctrl.io import read_user_text, write_csv
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams

LOG_REQUIRED = ("t_s", "x_m", "y_m", "psi_rad", "f_hz", "x_br_m", "alpha_rad")
LOG_OPTIONAL = ("u_m_s", "v_m_s", "r_rad_s")
TOW_COLUMNS = ("speed_m_s", "force_n")
THRUST_COLUMNS = ("f_hz", "wavelength_m", "speed_m_s", "force_n")
MIN_SAMPLES = 20
MIN_DURATION_S = 2.0


@dataclass(frozen=True)
class Log:
    """One logged run: measured position and heading, commanded inputs, optional velocities.

    ``y`` is (n, 3): north x (m), east y (m) and the unwrapped heading psi (rad);
    ``inputs`` is (n, 3): f (Hz), x_br (m), alpha (rad), row k held until ``t_s[k + 1]``;
    ``velocity`` is (n, 3) of u, v (m/s) and r (rad/s) when the log has them.
    """

    name: str
    t_s: np.ndarray
    y: np.ndarray
    inputs: np.ndarray
    velocity: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.t_s)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def to_csv(self, path: str | Path, wrap_heading: bool = True) -> Path:
        """Write the log in the columns :func:`load_log` reads (the heading wrapped to [-pi, pi), as an IMU's)."""
        psi = ssa(self.y[:, 2]) if wrap_heading else self.y[:, 2]
        cols = {"t_s": self.t_s, "x_m": self.y[:, 0], "y_m": self.y[:, 1], "psi_rad": psi,
                "f_hz": self.inputs[:, 0], "x_br_m": self.inputs[:, 1], "alpha_rad": self.inputs[:, 2]}
        if self.velocity is not None:
            cols.update({"u_m_s": self.velocity[:, 0], "v_m_s": self.velocity[:, 1], "r_rad_s": self.velocity[:, 2]})
        return write_csv(path, cols)


@dataclass(frozen=True)
class BenchData:
    """Towing-tank or thrust-stand rows: the conditions (f, wavelength, speed) and the measured force (N).

    Tow rows have f = 0 and their force is the drag the tow holds; thrust rows' force is the
    net surge force on the held vessel (fin thrust minus hull drag).
    """

    name: str
    kind: str                  # "tow" or "thrust"
    f_hz: np.ndarray
    wavelength_m: np.ndarray
    speed_m_s: np.ndarray
    force_n: np.ndarray

    @property
    def n(self) -> int:
        return len(self.force_n)


def parse_columns(text: str | None) -> dict[str, str]:
    """``--columns t_s=time,psi_rad=yaw``: kbctrl's column name -> the log's; UserError when malformed."""
    if not text:
        return {}
    known = LOG_REQUIRED + LOG_OPTIONAL
    mapping: dict[str, str] = {}
    for part in text.split(","):
        name, sep, theirs = (s.strip() for s in part.partition("="))
        if not sep or not name or not theirs:
            raise UserError(f"--columns {text!r}: expected NAME=COLUMN pairs separated by commas "
                            f"(e.g. t_s=time,psi_rad=yaw), got {part!r}")
        if name not in known:
            raise UserError(f"--columns {text!r}: unknown column '{name}' (expected one of: {', '.join(known)})")
        if name in mapping:
            raise UserError(f"--columns {text!r}: '{name}' is mapped twice")
        mapping[name] = theirs
    return mapping


def _read_table(path: Path, what: str) -> tuple[list[str], list[list[str]]]:
    text = read_user_text(path, f"a CSV {what}")
    rows = [row for row in csv.reader(text.splitlines()) if row and any(c.strip() for c in row)]
    if not rows:
        raise UserError(f"{path}: the file is empty, expected a CSV {what} with a header")
    return [c.strip() for c in rows[0]], rows[1:]


def _columns(path: Path, what: str, wanted: Iterable[str], optional: Iterable[str] = (),
             mapping: dict[str, str] | None = None) -> dict[str, np.ndarray]:
    """The named columns as float arrays, every value checked finite."""
    header, rows = _read_table(path, what)
    mapping = mapping or {}
    index = {name: i for i, name in enumerate(header)}
    want = list(wanted)
    out: dict[str, np.ndarray] = {}
    for name in want + list(optional):
        theirs = mapping.get(name, name)
        if theirs not in index:
            if name in want:
                alias = f" (mapped to '{theirs}')" if theirs != name else ""
                raise UserError(f"{path}: missing column '{name}'{alias}; the header has: {', '.join(header)}")
            continue
        col = index[theirs]
        values = np.empty(len(rows))
        for k, row in enumerate(rows):
            line = k + 2
            if col >= len(row):
                raise UserError(f"{path}: line {line} has {len(row)} values, the header {len(header)}")
            try:
                x = float(row[col])
            except ValueError:
                raise UserError(f"{path}: line {line}, column '{theirs}': expected a number, "
                                f"got {row[col]!r}") from None
            if not math.isfinite(x):
                raise UserError(f"{path}: line {line}, column '{theirs}': {row[col].strip()} "
                                f"(expected a finite number)")
            values[k] = x
        out[name] = values
    return out


def load_log(path: str | Path, params: VesselParams, columns: dict[str, str] | None = None) -> Log:
    """Read and check one logged run.

    Parameters
    ----------
    path : path
        A CSV with a header (see the module's docstring for the columns).
    params : VesselParams
        The vessel, to check that x_br lies on the fin.
    columns : dict, optional
        kbctrl's column name -> the log's column name, for logs named otherwise.

    Returns
    -------
    Log

    Raises
    ------
    UserError
        A missing column, a non-numeric or non-finite value, a time that does not strictly
        increase, x_br off the fin, or fewer than 20 samples or 2 s.
    """
    path = Path(path)
    cols = _columns(path, "log", LOG_REQUIRED, LOG_OPTIONAL, columns)
    t = cols["t_s"]
    if len(t) < MIN_SAMPLES or t[-1] - t[0] < MIN_DURATION_S:
        span = t[-1] - t[0] if len(t) else 0.0
        raise UserError(f"{path}: too short to fit: {len(t)} samples over {span:.3g} s "
                        f"(need at least {MIN_SAMPLES} samples and {MIN_DURATION_S:g} s)")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise UserError(f"{path}: time must strictly increase: line {k + 2} has t_s = {t[k]:.10g} after "
                        f"{t[k - 1]:.10g}")
    x_br = cols["x_br_m"]
    off = np.flatnonzero((x_br < -1e-9) | (x_br > params.l_fin_m + 1e-9))
    if off.size:
        k = int(off[0])
        raise UserError(f"{path}: line {k + 2}: x_br_m = {x_br[k]:.6g} is off the fin "
                        f"(expected 0 <= x_br <= L_fin = {params.l_fin_m:g} m)")
    y = np.column_stack([cols["x_m"], cols["y_m"], np.unwrap(cols["psi_rad"])])
    inputs = np.column_stack([cols["f_hz"], np.clip(x_br, 0.0, params.l_fin_m), cols["alpha_rad"]])
    velocity = None
    if all(name in cols for name in LOG_OPTIONAL):
        velocity = np.column_stack([cols[name] for name in LOG_OPTIONAL])
    return Log(path.name, t - t[0], y, inputs, velocity)


def load_bench(path: str | Path, kind: str) -> BenchData:
    """Read towing-tank or thrust-stand data.

    Parameters
    ----------
    path : path
        A CSV with a header: ``speed_m_s, force_n`` (tow) or ``f_hz, wavelength_m,
        speed_m_s, force_n`` (thrust stand).
    kind : {"tow", "thrust"}

    Returns
    -------
    BenchData

    Raises
    ------
    UserError
        A missing column, a non-finite value, fewer than 2 rows, a tow at speed 0 or a
        wavelength that is not positive.
    """
    path = Path(path)
    wanted = TOW_COLUMNS if kind == "tow" else THRUST_COLUMNS
    what = "of towing-tank data" if kind == "tow" else "of thrust-stand data"
    cols = _columns(path, what, wanted)
    n = len(cols["force_n"])
    if n < 2:
        raise UserError(f"{path}: {n} row(s); a fit needs at least 2 measurements")
    if kind == "tow":
        if np.any(cols["speed_m_s"] == 0):
            raise UserError(f"{path}: a tow at speed 0 measures no drag; every speed_m_s must be non-zero")
        return BenchData(path.name, kind, np.zeros(n), np.full(n, np.nan), cols["speed_m_s"], cols["force_n"])
    if np.any(cols["wavelength_m"] <= 0):
        k = int(np.flatnonzero(cols["wavelength_m"] <= 0)[0])
        raise UserError(f"{path}: line {k + 2}: wavelength_m must be positive, got {cols['wavelength_m'][k]:g}")
    return BenchData(path.name, kind, cols["f_hz"], cols["wavelength_m"], cols["speed_m_s"], cols["force_n"])


def write_bench(path: str | Path, data: BenchData) -> Path:
    """Write bench data in the columns :func:`load_bench` reads."""
    if data.kind == "tow":
        return write_csv(path, {"speed_m_s": data.speed_m_s, "force_n": data.force_n})
    return write_csv(path, {"f_hz": data.f_hz, "wavelength_m": data.wavelength_m, "speed_m_s": data.speed_m_s,
                            "force_n": data.force_n})
