"""Linear control design: trims and exact linearisation, LQR and PID with their gain schedules.

One way to build each controller: :func:`kbctrl.design.lqr.controller_from_config` and
:func:`kbctrl.design.pid.controller_from_config` give Simulator controllers;
:mod:`kbctrl.analysis` analyses the same designs.
"""
from kbctrl.design.linearize import Linearization, Trim, linearize, trim_straight, trim_turn
from kbctrl.design.lqr import LQRConfig, LQRController, LQRDesign, design_lqr, load_lqr_config, schedule_lqr
from kbctrl.design.pid import PIDConfig, PIDController, PIDDesign, PIDGains, design_pid, load_pid_config, schedule_pid
from kbctrl.design.servo import InputLimits, LinearLaw

__all__ = ["Linearization", "Trim", "linearize", "trim_straight", "trim_turn", "LQRConfig", "LQRController",
           "LQRDesign", "design_lqr", "load_lqr_config", "schedule_lqr", "PIDConfig", "PIDController", "PIDDesign",
           "PIDGains", "design_pid", "load_pid_config", "schedule_pid", "InputLimits", "LinearLaw"]
