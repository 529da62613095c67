"""One run of a campaign: a course under disturbances, noise and model mismatch.

A :class:`Scenario` is plain data (JSON-able, picklable), so a campaign can
ship it to a local process or a Dask worker; :func:`run_scenario` runs it and
returns a plain dict. The same scenario with the same seed always gives the
same result.

What a scenario can switch on (all off by default):

* ``current``: a water current in the world frame, uniform or a shear layer
  (see :class:`kbctrl.sim.disturbance.CurrentField`); every fidelity takes it
  through the velocity relative to the water.
* ``fidelity``: the MPC's model, ``"paper"`` (default) or ``"coupled"``;
  ``plant_fidelity``: the plant's (default: the MPC's), so a paper-model MPC
  can steer the coupled plant; ``plant_terms``: the coupled plant's terms
  (a mapping of :class:`kbctrl.model.CoupledTerms` fields, default all on).
* ``noise``: measurement noise on position, heading and yaw rate. The MPC then
  reads an extended Kalman filter's estimate instead of the true state.
* ``plant_scale``: the plant's parameters differ from the controller's model by
  these factors (e.g. ``{"c_t": 0.8, "c_d_surge": 1.2}``); ``k_munk`` and
  ``k_lift`` act on a coupled plant only.
* ``start_offset``: the run starts this far from the course's start pose
  (``{x_m, y_m, psi_deg}``, each optional), e.g. drawn initial conditions.
* ``input_lag_s``: a first-order lag on each fin input (f, x_br, alpha).
* ``mpc_settings``: MPC settings replacing the mpc_config's (e.g. ``{guidance: plan}``).
* ``acceptance_radius_m``: every waypoint's acceptance radius, in place of the course file's.
* ``estimator``: ``"truth"`` (the true state, no filter), ``"ekf"`` (the
  vessel's six states) or ``"ekf-current"`` (offset-free: the filter also
  estimates the current, and the MPC predicts with the estimate).
* ``estimator_tuning``: the filter's process noise and initial spread in place of
  :class:`kbctrl.mpc.estimator.EKFTuning`'s defaults (``{q_position_m: 0.005}``;
  the current's initial spread is the MPC setting ``current_prior_sigma_m_s``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kbctrl.errors import ConfigError
from kbctrl.model.config import check_keys, number
from kbctrl.model.dynamics import FIDELITIES, TERM_NAMES, CoupledTerms
from kbctrl.model.params import load_params
from kbctrl.mpc.course import load_course
from kbctrl.mpc.estimator import EKFObserver, EKFTuning
from kbctrl.mpc.mission import run_mission
from kbctrl.mpc.nmpc import PathMPC, load_mpc_settings
from kbctrl.resources import resolve
from kbctrl.sim.disturbance import CurrentField, Sensor
from kbctrl.sim.simulator import Simulator

ESTIMATORS = ("truth", "ekf", "ekf-current")
TUNING_KEYS = tuple(f.name for f in dataclasses.fields(EKFTuning) if f.name != "p0_current_m_s")
"""What ``estimator_tuning`` may set: the current's initial spread is the MPC's ``current_prior_sigma_m_s``."""
SCALABLE = ("c_t", "c_d_surge", "c_dc", "c_d_fin", "m_kg", "i_z_kg_m2", "a_surge", "a_sway", "a_yaw",
            "k_munk", "k_lift")
COUPLED_ONLY = ("k_munk", "k_lift")
START_OFFSET_KEYS = ("x_m", "y_m", "psi_deg")


@dataclass(frozen=True)
class Scenario:
    """Everything one run needs: plain data (JSON-able, picklable) for a local process or a Dask worker.

    Paths are taken as written from the current folder, else as the shipped file they name
    (``configs/paths/square.yaml``); each field below says what it switches on.
    """

    course: str
    seed: int = 0
    run_id: int = 0
    vessel_config: str = "configs/knifebot.yaml"
    mpc_config: str = "configs/mpc.yaml"
    solver: str = "rti"
    t_max_s: float | None = None
    rays: bool = False
    current: dict | None = None
    noise: dict | None = None
    plant_scale: dict = field(default_factory=dict)
    input_lag_s: tuple[float, float, float] | None = None
    estimator: str | None = None
    """Default: "truth" without noise, "ekf-current" with a current and noise, else "ekf"."""
    fidelity: str = "paper"
    """The MPC's (and the filter's) model."""
    plant_fidelity: str | None = None
    """The plant's model; default: the MPC's."""
    plant_terms: dict | None = None
    """The coupled plant's CoupledTerms as a mapping (e.g. {"lift": false}); default: all on."""
    start_offset: dict | None = None
    """Added to the course's start pose: {x_m, y_m, psi_deg}, each optional."""
    mpc_settings: dict | None = None
    """MPC settings that replace the mpc_config's, e.g. {"guidance": "plan"}."""
    acceptance_radius_m: float | None = None
    """Every waypoint's acceptance radius (m) in place of the course file's: one spec's circles
    (a tank's 0.25 m) on any course."""
    estimator_tuning: dict | None = None
    """The EKF's process noise and initial velocity spread (keys of :data:`TUNING_KEYS`, each > 0),
    in place of :class:`kbctrl.mpc.estimator.EKFTuning`'s defaults."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "scenario") -> Scenario:
        names = [f.name for f in dataclasses.fields(cls)]
        check_keys(data, where, required=("course",), optional=names)
        d = dict(data)
        for key in ("input_lag_s",):
            if d.get(key) is not None:
                if not isinstance(d[key], (list, tuple)):
                    raise ConfigError(f"{where}: '{key}' must be a list, got {d[key]!r}")
                d[key] = tuple(d[key])
        sc = cls(**d)
        sc.validate(where)
        return sc

    def resolved(self, path: str) -> Path:
        """A scenario's file: as written from the current folder, else the shipped one it names."""
        return resolve(path)

    @property
    def plant_fidelity_name(self) -> str:
        """The plant's fidelity: plant_fidelity, or the MPC's when it is not given."""
        return self.plant_fidelity or self.fidelity

    def start(self, course):
        """The course with its start pose moved by ``start_offset`` and its circles ``acceptance_radius_m``."""
        if self.acceptance_radius_m is not None:
            course = course.with_acceptance_radius(self.acceptance_radius_m)
        if not self.start_offset:
            return course
        o = self.start_offset
        return dataclasses.replace(course, start_xy_m=(course.start_xy_m[0] + float(o.get("x_m", 0.0)),
                                                       course.start_xy_m[1] + float(o.get("y_m", 0.0))),
                                   start_psi_rad=course.start_psi_rad + math.radians(float(o.get("psi_deg", 0.0))))

    @property
    def estimator_name(self) -> str:
        if self.estimator is not None:
            return self.estimator
        if self.noise is None:
            return "truth"
        return "ekf-current" if self.current is not None else "ekf"

    def validate(self, where: str = "scenario") -> None:
        for key in ("course", "vessel_config", "mpc_config", "solver"):
            if not isinstance(getattr(self, key), str):
                raise ConfigError(f"{where}: '{key}' must be a string, got {getattr(self, key)!r}")
        if self.mpc_settings is not None:
            if not isinstance(self.mpc_settings, dict):
                raise ConfigError(f"{where}: 'mpc_settings' must be a mapping, got {self.mpc_settings!r}")
            load_mpc_settings(self.resolved(self.mpc_config), overrides=self.mpc_settings)
        for key in ("seed", "run_id"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"{where}: '{key}' must be a whole number >= 0, got {v!r}")
        if not isinstance(self.rays, bool):
            raise ConfigError(f"{where}: 'rays' must be true or false, got {self.rays!r}")
        for key in ("plant_scale", "noise", "current", "start_offset"):
            v = getattr(self, key)
            if (v is not None or key == "plant_scale") and not isinstance(v, dict):
                raise ConfigError(f"{where}: '{key}' must be a mapping, got {v!r}")
        for key in ("fidelity", "plant_fidelity"):
            v = getattr(self, key)
            if (v is not None or key == "fidelity") and v not in FIDELITIES:
                raise ConfigError(f"{where}: '{key}' must be one of {', '.join(FIDELITIES)}, got {v!r}")
        if self.plant_terms is not None:
            if not isinstance(self.plant_terms, dict):
                raise ConfigError(f"{where}: 'plant_terms' must be a mapping of {', '.join(TERM_NAMES)} "
                                  f"to true/false, got {self.plant_terms!r}")
            if self.plant_fidelity_name != "coupled":
                raise ConfigError(f"{where}: 'plant_terms' needs plant_fidelity: coupled")
            check_keys(self.plant_terms, f"{where}: plant_terms", required=(), optional=TERM_NAMES)
            for key, b in self.plant_terms.items():
                if not isinstance(b, bool):
                    raise ConfigError(f"{where}: plant_terms.{key} must be true or false, got {b!r}")
        if self.estimator is not None and self.estimator not in ESTIMATORS:
            raise ConfigError(f"{where}: 'estimator' must be one of {', '.join(ESTIMATORS)}, got {self.estimator!r}")
        if self.estimator_tuning is not None:
            if not isinstance(self.estimator_tuning, dict):
                raise ConfigError(f"{where}: 'estimator_tuning' must be a mapping of {', '.join(TUNING_KEYS)}, "
                                  f"got {self.estimator_tuning!r}")
            if self.estimator_name == "truth":
                raise ConfigError(f"{where}: 'estimator_tuning' tunes a filter, but the run has none "
                                  f"(estimator: truth; give noise or an ekf estimator)")
            check_keys(self.estimator_tuning, f"{where}: estimator_tuning", required=(), optional=TUNING_KEYS)
            for key, value in self.estimator_tuning.items():
                number(value, f"{where}: estimator_tuning.{key}", positive=True)
        for key, value in self.plant_scale.items():
            if key not in SCALABLE:
                raise ConfigError(f"{where}: plant_scale '{key}' is not a scalable parameter "
                                  f"(expected one of {', '.join(SCALABLE)})")
            number(value, f"{where}: plant_scale.{key}", positive=True)
            if key in COUPLED_ONLY and self.plant_fidelity_name != "coupled":
                raise ConfigError(f"{where}: plant_scale '{key}' acts on the coupled fidelity only; "
                                  f"set plant_fidelity: coupled")
        if self.start_offset is not None:
            check_keys(self.start_offset, f"{where}: start_offset", required=(), optional=START_OFFSET_KEYS)
            for key, value in self.start_offset.items():
                number(value, f"{where}: start_offset.{key}")
        if self.input_lag_s is not None:
            if len(self.input_lag_s) != 3:
                raise ConfigError(f"{where}: 'input_lag_s' needs three time constants (f, x_br, alpha)")
            for i, tau in enumerate(self.input_lag_s):
                number(tau, f"{where}: input_lag_s[{i}]", nonneg=True)
        if self.noise is not None:
            check_keys(self.noise, f"{where}: noise", required=("position_m", "heading_deg", "yaw_rate_deg_s"))
            for key, value in self.noise.items():
                number(value, f"{where}: noise.{key}", nonneg=True)
        if self.current is not None:
            CurrentField.from_dict(self.current, f"{where}: current")
        if self.acceptance_radius_m is not None:
            number(self.acceptance_radius_m, f"{where}: acceptance_radius_m", positive=True)
        if self.t_max_s is not None and not (math.isfinite(self.t_max_s) and self.t_max_s > 0):
            raise ConfigError(f"{where}: 't_max_s' must be positive, got {self.t_max_s!r}")


@dataclass
class RunSetup:
    plant: Any
    mpc: Any
    sensor: Any


def setup_run(sc, params, settings, course) -> RunSetup:
    """The plant, the MPC and the observer for a scenario (kbctrl.campaign.scenario.Scenario).

    The MPC predicts with ``sc.fidelity``; the plant runs ``sc.plant_fidelity``
    (by default the same) with ``sc.plant_terms`` when it is coupled. Every
    fidelity takes the current; the MPC and the filter feel one only if the
    filter estimates it.
    """
    current = CurrentField.from_dict(sc.current) if sc.current is not None else None
    plant_params = params.replace(**{k: getattr(params, k) * v for k, v in sc.plant_scale.items()})
    plant_fidelity = sc.plant_fidelity_name
    plant_terms = None
    if plant_fidelity == "coupled":
        plant_terms = CoupledTerms(**sc.plant_terms) if sc.plant_terms is not None else CoupledTerms()
    plant = Simulator(plant_params, fidelity=plant_fidelity, terms=plant_terms,
                      current=current if current is not None else (0.0, 0.0), input_lag_s=sc.input_lag_s)
    estimator = sc.estimator_name
    mpc = PathMPC(params, settings, course, solver=sc.solver, rays=sc.rays, fidelity=sc.fidelity)
    observer = None
    if estimator != "truth":
        noise = sc.noise or {"position_m": 0.0, "heading_deg": 0.0, "yaw_rate_deg_s": 0.0}
        sensor = Sensor(noise["position_m"], noise["heading_deg"], noise["yaw_rate_deg_s"],
                        np.random.default_rng([sc.seed, sc.run_id]))
        observer = EKFObserver(params, settings.dt_s, sensor, estimate_current=(estimator == "ekf-current"),
                               fidelity=sc.fidelity,
                               current_prior=(settings.current_prior_north_m_s, settings.current_prior_east_m_s),
                               tuning=EKFTuning(p0_current_m_s=settings.current_prior_sigma_m_s,
                                                **{k: float(v) for k, v in (sc.estimator_tuning or {}).items()}))
    return RunSetup(plant, mpc, observer)


def run_scenario(scenario: Scenario | dict[str, Any]) -> dict:
    """Run one scenario: its plant, MPC and observer over its course.

    Parameters
    ----------
    scenario : Scenario or dict
        The run (a dict is checked as :meth:`Scenario.from_dict` does).

    Returns
    -------
    dict
        The mission summary (``finished``, ``cte_max_m``, ...), the scenario, the
        estimator's figures and the path at 1 Hz; JSON-able.
    """

    sc = scenario if isinstance(scenario, Scenario) else Scenario.from_dict(scenario)
    params = load_params(sc.resolved(sc.vessel_config))
    settings = load_mpc_settings(sc.resolved(sc.mpc_config), params, sc.mpc_settings)
    course = sc.start(load_course(sc.resolved(sc.course)))
    run = setup_run(sc, params, settings, course)
    res = run_mission(params, course, settings, solver=sc.solver, t_max_s=sc.t_max_s, rays=sc.rays,
                      plant=run.plant, mpc=run.mpc, sensor=run.sensor)
    out = res.summary()
    out["run_id"] = sc.run_id
    out["seed"] = sc.seed
    out["scenario"] = sc.to_dict()
    out["estimator"] = res.estimator_report()
    tr = res.trajectory
    step = max(1, int(round(1.0 / tr.dt_s)))
    out["path"] = {"t_s": tr.t_s[::step].round(3).tolist(), "x_m": tr.states[::step, 0].round(4).tolist(),
                   "y_m": tr.states[::step, 1].round(4).tolist()}
    return out
