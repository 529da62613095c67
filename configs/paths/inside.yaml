# Three waypoints 0.85 m apart, all inside the turning circle of the start: turning towards
# them only orbits them.
name: inside
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.25
waypoints:
  - [0.85, 0.0]
  - [0.85, 0.85]
  - [0.0, 0.85]
