# Zig-zag: 8 m legs with 120 deg heading changes at every turn (interior angle 60 deg).
name: zigzag
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 1.0
waypoints:
  - [8.0, 0.0]
  - [4.0, 6.928]
  - [12.0, 6.928]
  - [8.0, 13.856]
