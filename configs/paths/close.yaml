# The first waypoint is 1.2 m abeam to starboard: inside the minimum turning circle
# (radius 1.32 m in the paper fidelity, 0.87 m in the coupled: inside either), so no turn
# towards it can reach it. The vessel must open the distance first, then come back round.
name: close
start: {x: 0.0, y: 0.0, psi_deg: 0.0}
acceptance_radius: 0.5
waypoints:
  - {x: 0.0, y: 1.2}
  - [6.0, 1.2]
