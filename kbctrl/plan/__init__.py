"""Path planning above the MPC: feasible paths through a course's waypoints.

For a vessel with a minimum turning radius, forwards and with the reversed wave.
"""
