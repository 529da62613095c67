# Two waypoints straight behind the start: backing up with the reversed wave beats turning round.
name: astern
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.3
waypoints:
  - [-2.0, 0.0]
  - [-4.0, 0.0]
