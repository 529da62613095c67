# An 8 m square, clockwise seen from above (north up, east right), back to the start.
name: square
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 1.0
waypoints:
  - [8.0, 0.0]
  - [8.0, 8.0]
  - [0.0, 8.0]
  - [0.0, 0.0]
