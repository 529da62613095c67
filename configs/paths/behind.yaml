# The first waypoint lies behind the start heading: the vessel must turn round first.
name: behind
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 1.0
waypoints:
  - [-6.0, 0.0]
  - [-6.0, 6.0]
