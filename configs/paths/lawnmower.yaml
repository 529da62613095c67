# A lawnmower survey: lanes 5 m long and 1 m apart, each turn narrower than the turning circle.
name: lawnmower
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.3
waypoints:
  - [5.0, 0.0]
  - [5.0, 1.0]
  - [0.0, 1.0]
  - [0.0, 2.0]
  - [5.0, 2.0]
  - [5.0, 3.0]
