"""Closed-loop analyses of the LQR and PID designs: margins, Bode, steps, the envelope.

``python -m kbctrl.analysis`` (:mod:`kbctrl.analysis.cli`) prints and writes them.
"""
from kbctrl.analysis.loops import Analysis, Setup, analyse, envelope_margins, margins, setup_lqr, setup_pid, step_run

__all__ = ["Analysis", "Setup", "analyse", "envelope_margins", "margins", "setup_lqr", "setup_pid", "step_run"]
