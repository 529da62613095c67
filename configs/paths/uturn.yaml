# U-turn: out 8 m, across 4 m (about three turning radii), and back alongside the first leg.
name: uturn
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 1.0
waypoints:
  - [8.0, 0.0]
  - [8.0, 4.0]
  - [0.0, 4.0]
