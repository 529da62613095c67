"""Where to break the fin: the breaking point that maximises yaw authority, and the Fig. 6 map.

``python -m kbctrl.breakpoint`` (:mod:`kbctrl.breakpoint.cli`).
"""
from kbctrl.breakpoint.optimise import (
                                        OBJECTIVES,
                                        BreakpointResult,
                                        cruise_speed,
                                        optimise_breakpoint,
                                        yaw_moment,
                                        yaw_moment_map,
)

__all__ = ["OBJECTIVES", "BreakpointResult", "cruise_speed", "optimise_breakpoint", "yaw_moment", "yaw_moment_map"]
