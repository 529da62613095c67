"""kbctrl: a control-design and optimisation workbench for the Knifebot undulating-fin vessel.

The layers, each a subpackage, data flowing one way::

    kbctrl.model     configs -> checked parameters -> the one CasADi model, its integrators
    kbctrl.sim       the simulator, steady states, currents and sensors
    kbctrl.design    trims, exact linearisation, LQR and PID with gain schedules
    kbctrl.analysis  closed-loop margins, Bode and steps of those designs
    kbctrl.breakpoint  the breaking point that maximises yaw authority
    kbctrl.identify  coefficients fitted to logged runs and bench data; the experiment designer
    kbctrl.plan      Dubins / Reeds-Shepp paths through a course's waypoints, in still water or a current
    kbctrl.mpc       courses, guidance, the NMPC and the closed loop
    kbctrl.campaign  disturbed scenarios, Monte Carlo and sweeps, local or on Dask
    kbctrl.plots     figures from results

The names below are the public API; ``import kbctrl`` is cheap, each is imported on
first use. The shortest MPC run::

    import kbctrl
    params = kbctrl.load_params()
    result = kbctrl.run_mission(params, kbctrl.load_course("square"))
    print(result.summary()["finished"])
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.2.0"

_API: dict[str, str] = {
    # the model
    "load_params": "kbctrl.model.params", "VesselParams": "kbctrl.model.params",
    "build_model": "kbctrl.model.dynamics", "CoupledTerms": "kbctrl.model.dynamics",
    # simulation
    "Simulator": "kbctrl.sim.simulator", "Schedule": "kbctrl.sim.simulator", "SimResult": "kbctrl.sim.simulator",
    "steady_state": "kbctrl.sim.steady", "CurrentField": "kbctrl.sim.disturbance",
    # design and the breaking point
    "optimise_breakpoint": "kbctrl.breakpoint.optimise",
    "trim": "kbctrl.design.linearize", "linearize": "kbctrl.design.linearize",
    "design_lqr": "kbctrl.design.lqr", "design_pid": "kbctrl.design.pid",
    # path planning
    "turn_limits": "kbctrl.plan.turning", "plan_course": "kbctrl.plan.planner",
    "plan_course_in_current": "kbctrl.plan.planner",
    # the MPC
    "load_course": "kbctrl.mpc.course", "Course": "kbctrl.mpc.course",
    "PathMPC": "kbctrl.mpc.nmpc", "load_mpc_settings": "kbctrl.mpc.nmpc", "run_mission": "kbctrl.mpc.mission",
    # identification
    "fit_logs": "kbctrl.identify.fit", "load_log": "kbctrl.identify.logs", "load_bench": "kbctrl.identify.logs",
    "validate_prediction": "kbctrl.identify.validate", "design_experiment": "kbctrl.identify.design",
    # campaigns
    "Scenario": "kbctrl.campaign.scenario", "run_scenario": "kbctrl.campaign.scenario",
    "load_spec": "kbctrl.campaign.runner", "run_campaign": "kbctrl.campaign.runner",
}
__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'kbctrl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
