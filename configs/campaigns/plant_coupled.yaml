# The paper-model MPC (the paper's decoupled equations, directionally stable) steering the
# coupled plant (Coriolis and the reduced Munk moment, the fin's slender-body lift, strip
# cross-flow drag, the trailing segment's own line: directionally UNSTABLE at cruise, a
# straight fin spirals at about 1 m radius). The MPC's model knows none of that; its
# feedback every 0.4 s has to hold the vessel straight and through the square's corners.
# Each run draws what is not known about the coupled plant and how it sets off:
#   k_munk and k_lift, the two estimated factors of the coupled terms, +-20 % each
#     (configs/knifebot.yaml: 0.7 and 1.0, neither measured on this hull);
#   the start pose: heading +-45 deg off the first leg, position +-0.3 m.
# Still water, the true state measured: only the model's error differs between runs.
# Compare with coupled_mpc.yaml: the same runs (same seed: the same draws, run for run)
# with the coupled model in the MPC.
# 20 runs: 12 s with --workers 2 on the 2-core development machine.
name: plant_coupled
course: configs/paths/square.yaml
runs: 20
seed: 40
fidelity: paper              # the MPC's (and any filter's) model
plant_fidelity: coupled      # the plant's: every CoupledTerms term on (plant_terms to switch some off)
plant_scale:
  k_munk: {dist: uniform, low: 0.8, high: 1.2}
  k_lift: {dist: uniform, low: 0.8, high: 1.2}
start_offset:
  psi_deg: {dist: uniform, low: -45.0, high: 45.0}
  x_m: {dist: uniform, low: -0.3, high: 0.3}
  y_m: {dist: uniform, low: -0.3, high: 0.3}
solver: rti
success:
  cte_max_m: 2.0             # finished, and never more than 2 m (a quarter of a leg) off the course
