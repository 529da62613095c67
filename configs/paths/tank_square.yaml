# A 4 m square with 0.25 m acceptance circles: the tank benchmark (with a cross-current and
# noisy sensors in configs/campaigns/tank_square.yaml).
name: tank_square
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.25
waypoints:
  - [4.0, 0.0]
  - [4.0, 4.0]
  - [0.0, 4.0]
  - [0.0, 0.0]
