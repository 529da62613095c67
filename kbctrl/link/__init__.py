"""The topside link: the planner, the MPC and the estimator against a robot over the line protocol.

``python -m kbctrl.link --waypoints course.yaml --robot udp://HOST:PORT`` (:mod:`kbctrl.link.cli`).
"""
from kbctrl.link.topside import LinkResult, LinkSettings, Topside

__all__ = ["LinkResult", "LinkSettings", "Topside"]
