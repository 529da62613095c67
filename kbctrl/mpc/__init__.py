"""The NMPC: courses, line-of-sight guidance, the optimal-control problem and its solvers, the closed loop.

``python -m kbctrl.mpc --waypoints path.yaml`` (:mod:`kbctrl.mpc.cli`) is the main job.
"""
from kbctrl.mpc.course import Course, course_from_dict, load_course
from kbctrl.mpc.estimator import EKFObserver, EKFTuning
from kbctrl.mpc.mission import MissionResult, run_mission
from kbctrl.mpc.nmpc import MPCSettings, PathMPC, load_mpc_settings

__all__ = ["Course", "course_from_dict", "load_course", "EKFObserver", "EKFTuning", "MissionResult", "run_mission",
           "MPCSettings", "PathMPC", "load_mpc_settings"]
