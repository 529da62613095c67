# A U-turn 1.2 m wide in a tank: far narrower than the turning circle (about 3 m across at the
# input limits), so it needs a bulb turn forwards or a three-point turn with the reversed wave.
name: tank_uturn
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.3
waypoints:
  - [4.0, 0.0]
  - [4.0, 1.2]
  - [0.0, 1.2]
