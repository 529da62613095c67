"""The simulated robot: the vessel's plant behind the line protocol, in scaled wall-clock time.

``python -m kbctrl.robot --listen udp://127.0.0.1:PORT`` (:mod:`kbctrl.robot.cli`).
"""
from kbctrl.robot.robot import RobotSettings, SimRobot

__all__ = ["RobotSettings", "SimRobot"]
