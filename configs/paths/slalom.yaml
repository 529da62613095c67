# A slalom: gates 2 m apart along the course, 1.6 m from side to side.
name: slalom
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.3
waypoints:
  - [2.0, 0.8]
  - [4.0, -0.8]
  - [6.0, 0.8]
  - [8.0, -0.8]
  - [10.0, 0.0]
