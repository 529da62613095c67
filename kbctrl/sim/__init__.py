"""Simulation: the fixed-step simulator, steady states and turning radii, currents and sensors.

``python -m kbctrl.sim`` (:mod:`kbctrl.sim.cli`) runs straight swimming, then a turn.
"""
from kbctrl.sim.disturbance import CurrentField, Sensor
from kbctrl.sim.simulator import DT_PAPER_S, Controller, Schedule, SimResult, Simulator
from kbctrl.sim.steady import SteadyState, SteadyStateError, min_turn_radius, steady_state

__all__ = ["CurrentField", "Sensor", "DT_PAPER_S", "Controller", "Schedule", "SimResult", "Simulator",
           "SteadyState", "SteadyStateError", "min_turn_radius", "steady_state"]
