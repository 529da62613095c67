# Nonlinear MPC defaults (kbctrl.mpc.nmpc). Units in the keys; the reason for each value beside it.

# Sampling and horizon
dt_s: 0.4           # MPC sample time: the yaw dynamics' time constants are 3-10 s, so 2.5 Hz resolves them; so are
                    # the coupled fidelity's sway-yaw poles at 3 Hz, -1.44 and +0.39 1/s (0.7 s, and 2.5 s to grow e-fold)
horizon: 25         # stages: 25 x 0.4 s = 10 s of prediction. A 90 deg turn takes ~13 s at full authority; with
                    # a 6 s horizon the MPC turned myopic (it slowed down in a turn downstream of a current, where
                    # every metre swum first takes it further off), with 10 s it completes its turns (measured)
horizon_yaw_reversals: 1.6  # ... and at least this many of the model's yaw reversal times (from its tightest turn one
                    # way, full deflection the other, until the yaw rate comes through zero: kbctrl.sim.steady.
                    # yaw_reversal_s, at the plan's wave frequency; 0: horizon alone). The paper model reverses in
                    # 3.8 s and keeps 25 stages; the coupled fidelity's yaw runs on (8.9 s): 36 stages, 14.4 s.
                    # 40 random tank courses, coupled, time / reference median, max, over 1.25: 25 stages 1.16, 2.60,
                    # 14 (seed 0), 1.12, 2.33, 17 (seed 1); 35: 1.11, 1.56, 9 and 1.12, 1.75, 10; 45 (the first 28
                    # of seed 0): the same as 35 (7 over 1.25 either way, 0.3 % longer); 25 x 0.5 s: 1.17, 1.88, 13
rk4_substeps: 1     # RK4 steps per stage in the prediction: at 0.4 s the fastest mode (surge, ~1 /s) is resolved
solver: rti         # rti: SQP real-time iteration, its QP by qp_solver (default); ipopt: the full NLP to convergence (reference)

# Input limits (the vessel's own f_max, x_br <= L_fin and the x_br-alpha coupling come from configs/knifebot.yaml)
f_min_hz: -2.0      # a reversed wave up to 2 Hz may brake and back (0.17 m/s astern, below the plan's 0.20 forwards;
                    # the paper tested |f| to 3 Hz, the sign only sets the wave's direction); 0 forbids reversing.
                    # Measured (bench_manoeuvre.py, paper fidelity; time / the reference planner's, median, max):
                    # 20 random tank courses -1 Hz 1.31, 1.81; -1.5: 0.91, 1.36; -2: 0.80, 1.09; -2.5: 0.70, 1.15;
                    # -3: 0.64, 1.19 (backing then outruns the forward plan); the 6 tank courses -1: max 1.50
                    # (waypoints inside the turning circle), -1.5: 0.93, -2: 1.03
f_max_hz: 3.0       # the fastest wave the paper tested; must not exceed knifebot.yaml's f_max
alpha_max_deg: 80.0 # box on |alpha| so tan(alpha) stays finite; the coupling is the real limit below this
rate_f_hz_s: 1.5    # wave-frequency slew: the firmware ramps f smoothly, ~2 s from rest to full speed
rate_x_br_m_s: 0.10 # breaking-point slew: the whole fin in 3 s, two rays (40 mm) per 0.4 s sample
rate_alpha_deg_s: 60.0  # trailing-segment slew: the ray motors move the mean angle well faster; 60 deg/s keeps
                        # the fin's mean shape quasi-steady, as the force model assumes

# Guidance (line of sight on the active segment, see kbctrl/mpc/guidance.py)
u_ref_m_s: 0.14     # cruise surge speed (the LOS guidance's; the planned path has its own below): steady at f = 1.7 Hz
lookahead_m: 2.5    # LOS lookahead: about twice the minimum turning radius (1.32 m paper, 0.87 m coupled fidelity), so the
                    # heading loop converges without overshoot
turn_margin: 1.15   # los guidance: a waypoint inside 1.15 x the minimum turning circle is treated as unreachable by turning

# Planned-path guidance (kbctrl/mpc/tracking.py, the planner in kbctrl/plan/)
guidance: plan      # plan (default): the MPC tracks a Dubins / Reeds-Shepp path planned through all waypoints (dynamic
                    # programming over the headings at the waypoints; in a current, planned in the water's frame),
                    # replanning when off it; los: line of sight on the straight legs between waypoints. Measured
                    # (benchmarks/bench_manoeuvre.py, 11 courses x 2 fidelities): plan finishes all 22 (los 20: not
                    # the slalom, not the waypoints inside the turning circle, paper fidelity) and is faster on every
                    # tank course; the tank_square campaign (noisy, in a current) is run with it. LOS is faster on
                    # the wide courses with 1 m circles, which it cuts (the planner goes through the centres)
plan_headings: 36   # headings searched at each waypoint (10 deg), besides the headings of the lines between waypoints
plan_reverse: auto  # allow the reversed wave on the plan where backing is faster: true (backing along arcs and lines:
                    # Reeds-Shepp legs), false (forwards only), or auto: backing arcs where the model steers astern
                    # with its fin (the paper fidelity), backing along straight lines only where it does not (the
                    # coupled fidelity: backing from straight at the short trailing segments, the fin's +alpha
                    # first yaws it one way and the unstable Munk mode settles it on the other after ~30 s, so a
                    # backing arc cannot be steered there, but a line can be held). Coupled fidelity, 20 random tank courses (time / reference, median, max,
                    # over 1.25): forwards only 1.56, 2.73, 20; straight backing 1.44, 2.21, 15; the 6 tank courses
                    # max 1.92 (inside) against 1.49. At its long trailing segments (x_br_reverse_m) the coupled
                    # fin does steer astern, but arcs planned there (plan_reverse: true, 2026-12-23, seed 0) did
                    # worse than straights: at w_x_br_reverse 20 seed 0 19/20 finished, median 1.30, max 2.82, against
                    # 20/20, 1.29, 1.62; at 5 seeds 0 and 1 1.17, 2.68, 9 over and 1.14, 2.84, 9 against 1.18, 2.51,
                    # 8 and 1.06, 1.75, 5 (inside 1.46 -> 0.96, but the slalom 1.21 -> 1.60). Bimodal: 0.69-0.76 on
                    # four courses, 2.2-2.7 on four where the vessel hovered at |f| < 0.5 Hz at the start of a
                    # backing arc (rand0-8: 25 s, until the lag rule's third replan went forwards only)
plan_turn_margin: 1.5   # the plan's radii are the model's minimum turning radii times this: the yaw rate takes
                        # about 10 s to build up (Fig. 7), 1.4 m at cruise, so arcs at the minimum radius cannot be
                        # entered on time; at 1.15 the vessel fell off the arcs of the tank courses (measured)
plan_turn_in: 2.55      # ... and at least this many of the vessel's turn-in distances (the distance it sails into
                        # its tightest turn before the yaw rate is 63 % of the turn's; all forces scale with f^2, so
                        # it does not depend on f): this vessel 0.77 m, 0.58 of its radius, so 1.5 holds; a vessel
                        # with 1.4 times the mass and 1.5 times the yaw inertia turns in over 1.14 m at the same
                        # radius and plans at 2.2 (20 random courses, seeds 0 and 1, time / reference median, max,
                        # runs over 1.25: at 1.5 0.86, 1.43, 1 and 1.01, 2.05, 3; at 2.2 0.90, 1.20, 0 and 0.90,
                        # 1.32, 2, the replans 24 -> 9 on seed 1; the two left sail plans of 1.0-1.2 of the reference).
                        # Only where the straight run is directionally stable: the coupled fidelity's unstable yaw
                        # runs on by itself, and a margin of 2.4 there (what the rule would give) only made the plans
                        # longer (seed 0: median 1.47 -> 1.52, max 2.64 -> 2.47, over 1.25 14 -> 17). 0: off
plan_reverse_speed: 1.0 # the planned backing speed as a fraction of the speed at f_min
plan_speed_m_s: 0.20    # the planned path's forward speed through the water (f about 2.4 Hz, 0.6 Hz below f_max; these
                        # settings on a vessel whose straight speed at f_max is below it: 0.8 of that, warned). The
                        # turning radius does not depend on f in this model, so a faster plan is shorter in time on
                        # arcs and straights alike. Measured on the 11 courses, plan_approach_speed_m_s 0 (time / the
                        # reference planner's at 0.14 m/s; paper median, max / coupled median, max): 0.14: 1.07,
                        # 1.61 / 1.14, 2.52; 0.18: 0.90, 1.54 / 0.90, 2.02; 0.20: 0.82, 1.46 / 0.81, 1.84; 0.22:
                        # 0.75, 1.19 / 0.74, 1.70. Faster, the noisy tank campaign missed more circles (100 runs:
                        # 99 succeed at 0.14, 96 at 0.18, 98 at 0.20): hence the approach speed below
plan_approach_speed_m_s: 0.14  # forward speed near the active waypoint: along the path within its acceptance radius
                               # + 0.35 m of it (0.6 m at least, where the cross-track error weighs twice), so the
                               # circle is entered and crossed slower (0: the plan's speed throughout).
                               # tank_square campaign at plan_speed 0.20: 100/100 succeed with it (95.9 s median),
                               # 98/100 without (91.8 s); the 11 courses: paper 0.85 / 1.50, coupled 0.83 / 1.92
plan_cross_track_scale: 2.0  # factor on the cross-track residual on the planned path (4 x w_cross_track as weight): the
                             # horizon then starts each turn before its arc, as the yaw rate needs ~10 s to build up; at
                             # 1.0 the narrow U-turn and the waypoints inside the turning circle failed, at 2.0 all 11
                             # courses finish, at 4.0 too but slower (lawnmower 195 s against 171 s)
plan_lookahead_m: 2.5   # LOS lookahead on the planned path's tangent (a stage parameter, so both guidances share one
                        # compiled OCP). Until 2026-12-16 the OCP used lookahead_m whatever this said (0.8 then), so
                        # every plan figure before was measured at 2.5. Measured on the 11 courses (ratio to the
                        # reference, paper max / slalom / coupled max): 0.8: 1.45 / 1.37 / 3.65; 1.2: 1.49 / 1.34 /
                        # 3.71; 1.6: 1.51 / 1.34 / 3.89; 2.5: 1.61 / 1.26 / 3.77. Shorter ones follow the arcs more
                        # tightly but overshoot the slalom's gates (a replan); 2.5 keeps every paper course but one
                        # within 1.26
plan_sample_m: 0.05     # spacing of the path samples the predicted positions are projected onto
plan_cusp_tolerance_m: 0.2  # a cusp counts as reached this far short of it (twice that once the vessel has stopped
                            # half its leg's way on, or backs off along a plan's first leg: README, "Manoeuvring");
                            # a cusp on a waypoint not yet reached, only 0.02 m short of it, for the vessel and its
                            # predicted stages alike, so that the plan sails to the waypoint, not 0.2 m short of it
plan_cusp_brake_m: 0.0  # taper the speed reference over this distance before a cusp (0: none; the horizon brakes)
plan_replan_distance_m: 0.6  # replan when the vessel is this far off the path, or this far plus the acceptance
                             # radius past a waypoint it missed (a planned re-approach)
plan_abort_stages: 5    # abort an approach the prediction misses (0: never): when the MPC's predicted path comes
                        # closest to the active waypoint within this many stages ahead (2 s), outside the circle the
                        # controller counts (radius less the estimate's margin) by at most plan_replan_distance_m (a
                        # near miss: further off, the vessel is not on its plan yet, as when it starts from rest),
                        # two samples in a row and 3 s or more after the last plan, replan from the pose (the
                        # planner's manoeuvre, backing where faster) rather than pass outside and re-approach after
                        # the miss. Counted in the summary's aborted_approaches, apart from missed_approaches.
                        # Noisy tank campaign (inside, 0.05 m/s cross-current, seed 4343, 100 runs): 97/100 ->
                        # 100/100 without a missed approach, 16 runs with an abort (10 stages: 26); p95 time 56.7 ->
                        # 44.7 s, median 27.0 -> 27.1 s
plan_in_current: false  # plan in the water's frame with the estimator's current (waypoints drifting by -c t, the
                        # path over ground the trochoid the vessel sails), replanning when the estimate moves by
                        # 0.02 m/s. With the current known it finishes the tank courses in 0.05 m/s cross-current
                        # with no replan; with the EKF's converging estimate its replans cost more than they gain
                        # (tank_square campaign: 19/50 clean with, 22/40 without), so off: the plan is made in still
                        # water and the MPC's prediction alone takes the estimated current
current_prior_north_m_s: 0.0 # the current (north, east; m/s) known before the run, e.g. a tank's pump current: the
current_prior_east_m_s: 0.0  # MPC predicts with it until an estimator gives its estimate, the offset-free EKF starts
                             # from it, and the plan is made for it in the water's frame. tank_square campaign
                             # (100 runs): 48 clean and 95 finished with the 0.05 m/s prior east, 56 and 89 without
current_prior_sigma_m_s: 0.1 # the spread of that prior (m/s, one standard deviation per axis) the offset-free EKF starts
                             # with: 0.1 for a current not known, less for one that is. With a 0.05 m/s prior at 0.1, the
                             # estimate swung by 0.05 m/s in the first seconds of a run, through 0 and round to the north,
                             # and a vessel backing across the current steered for the wrong one and missed its first
                             # waypoint. Tank campaigns (0.25 m circles, noise.yaml, the 0.05 m/s pump current, 50 runs
                             # each, seed 7): astern 47 -> 50 clean, lawnmower 48 -> 49, inside 49 -> 48 at 0.02
plan_current_replan_s: 10.0  # with plan_in_current: replan on a changed estimate at most this often (s)
plan_replan_on_current: true # with plan_in_current: replan when the estimate has moved 0.02 m/s from the plan's; false:
                             # the estimate enters only the plans made for other reasons
plan_cusp_s: 1.5        # time charged per cusp in the plan's objective: slewing f from the plan's forward wave to the
                        # full reversed one takes 2.9 s, swum at about half speed, so about half of it is lost against
                        # an instant reversal. Measured with the final gate (paper, time / reference): 20 random tank
                        # courses seed 1 max 1.31 -> 1.17 (no more backing legs of a few cm between two cusps, where
                        # the vessel hovered), seed 0 max 1.05 -> 1.09, the 11 shipped max 1.12 -> 0.88 (the slalom
                        # without replans); tank_square campaign 100/100 either way (p95 time 137.6 -> 120.2 s);
                        # coupled seed 0 median 1.36 -> 1.45, seed 1 1.17 -> 1.18, the slalom 1.28 -> 1.19. At 3 s
                        # the campaign fell to 98/100 (95/100 before the final gate)
                        # (paper); coupled, 40 random courses (seed 0, 2026-12-24): 3 s 2569.0 s in all against 2519.8, 5 over
                        # 1.25 of the reference either way
plan_start_motion: false  # true: a replan weighs how the vessel moves, a plan that sets off against it starting
                        # with a cusp charged plan_cusp_s times its speed as a fraction of the plan's that way
                        # (plan_course's start_direction). Measured (bench_manoeuvre --random 40, time / reference):
                        # it changed 1 random paper course in 40 (seed 0: rand0-20 0.87 -> 1.28, a 0.26 m forward
                        # stub before the cusp it would otherwise start with, then three aborted approaches) and 1
                        # coupled one (seed 0: rand0-19 1.03 -> 0.97). Not enough to take it: off
plan_lag_fraction: 0.25 # replan when over the last plan_lag_s the vessel moved along the path less than this fraction
plan_lag_s: 8.0         # of the plan's speed there (0: off): a vessel hovering off its backing leg creeps along it and
                        # never trips the stall rule (15 s without progress). Paper fidelity: inside 89.4 -> 77.3 s,
                        # behind 163.0 -> 131.6 s, the 9 other courses unchanged; coupled: inside and slalom now finish
plan_cusp_replan_deg: 0.0  # replan on reaching a cusp with the heading off the plan's there by more than this (deg;
                        # 0: never): stopped there, the vessel starts the next leg from its own pose instead of
                        # steering back onto a leg laid from the plan's. Off: at 10 deg, measured 2026-12-20 (time /
                        # reference, median and max), it helped where the MPC's model is the plant's, most on the
                        # coupled fidelity (random tank courses seed 0 1.47, 2.64 -> 1.45, 2.44, seed 1 1.17, 1.97 ->
                        # 1.16, 1.94; inside 1.49 -> 1.44, slalom 1.57 -> 1.49; paper seed 0 0.78, 1.21 -> 0.79,
                        # 1.08, seed 1 0.84, 1.17 -> 0.85, 1.21, the 11 shipped median 0.74 -> 0.76), but the
                        # paper-model MPC on the coupled plant (plant_coupled) fell from 14 to 11 of 20 (19 finished),
                        # replanning at every cusp its model mispredicts; the tank campaign 100/100 either way
plan_cusp_hold: true    # a cusp the last references turned at holds: the stage that followed the next leg then
                        # follows it now (one stage earlier), while its prediction is within twice the cusp's
                        # tolerance of the cusp. Without it the plans alternated from sample to sample near a cusp
                        # (braking short of it, then sailing past), the first input crawled between the two, and the
                        # preparation iterated at every such sample (measured below, 2026-12-24)
plan_waypoint_focus: 2.0 # factor on the cross-track residual within 0.6 m (along the path) of the active waypoint
plan_waypoint_lookahead_m: 0.0  # the line of sight's lookahead within those 0.6 m (0: plan_lookahead_m there too), so
                        # the vessel steers back onto the path harder where the circle is. At 1.2 (2026-12-24, time /
                        # reference; paper random courses, 40 each, median, max, over 1.25): seed 0 0.78, 1.65, 1
                        # against 0.79, 1.71, 2; seed 1 0.82, 1.23, 0 against 0.82, 1.40, 2 (its missed approach
                        # gone, replans 50 -> 43 over both); but seed 2 0.82, 1.23, 0 against 0.80, 1.14, 0, coupled
                        # seed 0 1.15, 2.56, 14 against 1.14, 2.51, 13, tank_uturn 63.2 -> 69.7 s, and the six tank
                        # campaigns 345/350 clean against 346: no better overall, so off
plan_pass_within: 0.5   # the plan may pass each waypoint up to this fraction of its counted circle's radius off its
                        # centre (a waypoint counts once inside the circle): after the search at the centres, a
                        # second one near the chosen headings (+-20 deg) with offsets -r, 0, r; the last waypoint
                        # through its centre; steering on an estimate, 3 of its progress margins are given up
                        # from the offset (the noisy tank: none left). 0: through the centres. Random paper
                        # courses (bench_manoeuvre --random 40, seeds 0, 1, 2), total time 2173.4, 2279.8, 2127.9 s
                        # -> 2058.6, 2175.2, 2010.7 s (-5 %), over 1.25 of the reference 1, 1, 1 -> 0, 1, 0 (max
                        # 1.50, 1.37, 1.32 -> 1.14, 1.37, 1.15); coupled seed 0 2631.3 -> 2547.5 s, max 1.65 -> 1.47.
                        # With the last waypoint off centre too: 2064.2, 2163.4, 2065.9 s, max 1.25, 1.19, 1.28.
                        # With the whole offset steering on an estimate, the noisy tank campaign (seed 4343) aborted
                        # approaches 2-4 times as often (inside 85 -> 59 of 100 runs with none) and lawnmower was clean
                        # in 46 of 50 runs against 50; with the three margins given up its 750 runs sail as through the
                        # centres, bit for bit
plan_pass_straight_m: 0.0    # pass each waypoint on a straight this long: 0.6 m made the noisy tank campaign no
                             # better (13/24 clean) and the courses slower (lawnmower 192 s against 171 s)
waypoint_margin_sigma: 1.0   # steering on an estimate, the controller counts a waypoint this many standard deviations
                             # of its position estimate inside the circle (8 noisy runs: 7 clean at 1, 6 at 2, 5 at 0)
waypoint_final_gate: true    # steering on an estimate, the last waypoint counts where the estimate passes level with
                             # it (the gate rule, within the margin), not where it enters the circle: the run ends
                             # there, and a count the true position does not share is a failed run. tank_square
                             # campaign (100 runs): 100 clean with it, 97 without
waypoint_rule: circle   # circle: a waypoint counts when the path enters its acceptance circle; gate: when it crosses
                        # the line through the waypoint perpendicular to the planned course, within the radius
cost_gap_every: 10      # every this many steps, solve the NLP to convergence at the same state for rti_cost_gap (0: off)

# Cost weights (each on a squared residual; scales: 1 m cross-track ~ 0.14 m/s speed error ~ 1 rad heading)
w_cross_track: 2.0
w_heading: 1.0      # on |h(psi) - h_ref|^2, h the unit heading vector (chordal, no angle wrapping). Heavier heading
                    # weights made the one-iteration RTI slow down in sharp turns where the converged NLP speeds up
w_speed: 50.0
w_f: 0.01           # regularisation of f towards the steady wave of the stage's speed reference (the cruise f
                    # forwards, about f_min backing: before, a backing f was pulled towards the forward cruise f,
                    # which made hovering cheaper than backing; waypoints inside the turning circle 1.98 -> 1.61)
w_x_br: 1.0         # weak regularisation of x_br towards x_br_nominal_m forwards and x_br_reverse_m on the plan's
                    # backing stages, leaving the MPC free to move the break
x_br_nominal_m: 0.04
x_br_reverse_m: auto  # the breaking point backing (m), or auto: x_br_nominal_m where the fin steers astern at it
                    # (the paper fidelity: its turn astern goes the fin's way at every ray), else the middle of the
                    # rays where it does (kbctrl.plan.turning.astern_breaking_point): the coupled fidelity at
                    # -2 Hz steers astern from 0.16 to 0.30 m, so 0.23 m; at the short trailing segments its
                    # fin first yaws it one way and the unstable Munk mode settles the turn on the other
w_x_br_reverse: 5.0   # the weight of x_br's regularisation on every stage, in place of w_x_br, where the breaking
                    # point astern is not the nominal one, so that the MPC carries x_br between the two at each cusp.
                    # At w_x_br the RTI left it where the last leg had it: the tail's rays carried into a forward
                    # leg, where the coupled fin steers the wrong way first. Coupled fidelity, 2026-12-23, 20
                    # random tank courses of seeds 0 and 1 (time / reference median, max, over 1.25) and the 11
                    # shipped courses (max, over): x_br_nominal_m throughout 1.47, 2.51, 14 and 1.19, 1.93, 8; 1.47,
                    # 1 (the slalom 1.19). 0.23 m astern at 5: 1.18, 2.51, 8 and 1.06, 1.75, 5; 1.46, 1 (slalom
                    # 1.21). At 20: 1.29, 1.62, 10 and 1.02, 2.21, 6; 1.47, 2 (slalom 1.44). 20 on the backing stages
                    # alone, 1 forwards, 0.22 m: seed 0 1.40, 3.33, 14 (0.26 m: 16/20 finished). The paper fidelity
                    # (astern at the nominal) keeps w_x_br: at 20 its seed 0 went 0.78, 1.23, 0 -> 0.79, 1.10, 0 and
                    # seed 1 0.83, 1.40, 1 -> 0.83, 1.85, 2
w_alpha: 0.2
w_rate_f: 0.5
w_rate_x_br: 50.0
w_rate_alpha: 1.0
w_slack: 100.0      # L1 penalty on the softened coupling (dimensionless, per unit of C): exact, zero when feasible

# Actuator realism
f_step_hz: 0.0      # quantise f to the firmware's steps (the robot takes 0.5 Hz): the QP relaxes f, the applied f is
                    # the nearest step within its bounds and rate limit, as --rays does for x_br (0: continuous)

# Solver options
budget_ms: 0.0      # hard time budget of the feedback phase (ms; 0: none). On an overrun the shifted plan's input is
                    # applied and counted (budget_overruns); OSQP is told to stop at the budget, the other QP
                    # solvers are judged after their solve
rti_step_damping: 0.1  # Levenberg-Marquardt term on the RTI's step in the inputs (a step of one sample's rate limit in one
                    # input costs 0.05): the full-step SQP has no line search, and on the coupled fidelity (directionally
                    # unstable) its undamped steps chattered x_br along the coupling and let turns run on. 5 courses x 16
                    # start poses (the course's own and 15 drawn: heading uniform over the circle, position +-0.5 m),
                    # coupled plant and MPC: finished
                    # 55/80 undamped, 80/80 at 0.1 with no solver failure; 0.03 and 0.05 finish all but fail 50 and 12
                    # QPs, 0.2 misses the close course's first waypoint 6 times in 16. The paper-model MPC on the coupled
                    # plant (4 starts per course): 8/20 undamped, 20/20 at 0.1. Paper fidelity: 80/80 either way, the
                    # runs 4 % longer in all; on the shipped courses the closed-loop cost is 3-8 % higher on square,
                    # uturn, zigzag and 2-3 % lower on behind, close. It damps the step only: a converged SQP solves
                    # the same NLP (tested)
preparation_iterations: auto  # advanced-step RTI: after a feedback whose QP moved the plan's inputs by sqp_step_tol
                    # rate limits or more, up to this many more Gauss-Newton iterations in the preparation phase, on
                    # the problem of the state the plan predicts for the next sample (0: plain RTI). The feedback
                    # stays one QP. With none the RTI stalled where a turn's yaw ran on into the pumps' current: it
                    # cut the wave to hold the cross-track error and lost the yaw authority it needed (f^2) to turn
                    # back. Tank campaign (100 runs, then): 87 clean with 0, 98 with 2. auto (since 2026-12-24): 1
                    # with the planned guidance, 2 with los. With the sensitivity feedback the preparation solves
                    # every QP of a sample, and a second iteration (9 % of the samples) set the whole step's p99:
                    # bench_realtime, 1.49-1.75 ms in 4 runs with 2, 1.11-1.31 in 5 with 1 (and 1.91 in a slow minute);
                    # on the planned path the tank does not tell them apart (seeds 42 and 4343, 6 courses, 750 noisy
                    # runs in a current: 744 clean with 1, 744 with 2), random paper courses (bench_manoeuvre --random
                    # 40, seeds 0-2) take 1.6-2.4 % longer in all, 1, 1, 1 over 1.25 of the reference against 1, 2, 1,
                    # coupled (seed 0) the same total, 4 over either way. The LOS guidance's references jump at each
                    # waypoint, and there the second iteration counts: the coupled behind 104.0 s with 2 against 176.8
                    # with 1, close 98.4 against 120.5
preparation_budget_iterations: 0  # the interior-point iterations a sample's QPs may take (its feedback's counted
                    # first) before the advanced-step preparation stops: its first QP is always made, a further one
                    # only while the sample is under this (0: no budget). Counted in iterations, not seconds, so that a
                    # run is the same on any machine. At 8 it bounds the samples at the whole step's p99 (4 courses:
                    # per-sample p99 14.9 -> 11 iterations paper, 18.5 -> 16 coupled), but the preparations it stops
                    # cost manoeuvres: random paper courses (bench_manoeuvre --random 20, seeds 0 and 1) max 1.26 and
                    # 1.76 of the reference, 3 over 1.25, against 1.23 and 1.40, 1 over, without (at 10: 1.25, 2.10,
                    # 2 over); the noisy tank campaign p95 127.0 and 129.3 s against 116.0 and 115.0 (success 100 and
                    # 99 of 100 against 99 and 99). So it is off: a controller on a slower computer may want it
rti_feedback: auto # the feedback phase. sensitivity: the preparation solves the QP at the predicted state and
                   # keeps the interior point's KKT factorisation at its exit, so that the feedback is one solve
                   # of that KKT system with the measured state's change (a tangential predictor: the QP's
                   # solution while its active set holds); where that step takes a side of one of the QP's
                   # inequality rows past its bound or would release an active one (its multiplier changing
                   # sign: an active set that changes) the QP is solved after all (sensitivity_feedbacks counts
                   # the others). It never re-prepares in the feedback: a QP prepared before the active
                   # waypoint or the plan changed gives that sample's input. Needs qp_solver hpipm through its
                   # direct driver (a C compiler) and sqp_iterations 1. qp: the feedback solves the prepared
                   # QP at the measured state. auto (default): sensitivity where it can run, else qp; the
                   # summary's rti_feedback says which ran. 4 courses (square, uturn, slalom, tank_square,
                   # bench_realtime.py, 2026-12-24, one run): feedback median 0.089 ms against qp's 0.187, p99
                   # 0.234 against 0.787, the whole step 0.534 against 0.461 (p99 2.144, 2.137); the tank
                   # campaigns 349/350 clean against 348/350, each course 0-1.2 s slower at p50 (no
                   # re-preparation); 120 random paper courses 2 over 1.25 of the reference against 3, 0.8 %
                   # slower in all; 40 coupled ones 7 over against 8, 0.5 % slower
feedback_reprepare: true  # rti_feedback qp: a waypoint reached since the preparation, the feedback prepares the
                   # sample again for the new one (linearisation and loading, ~0.5 ms) before its QP; false: it solves the QP
                   # prepared for the old waypoint (its references one sample old) and the next preparation takes
                   # the change, so that after the first sample the feedback is always one QP on a prepared one
                   # (what rti_feedback: sensitivity does). 4 courses (square, uturn, slalom, tank_square), paper,
                   # 2026-12-23: 12 of 1111 samples re-prepared (median 0.47 ms); without, each course 0.2-0.7 s
                   # slower (166.1, 103.4, 84.9, 90.5 -> 166.4, 103.6, 85.5, 91.2 s) and the feedback's p99
                   # 0.665 -> 0.62-0.65 ms on a loaded machine, within its noise
sqp_iterations: 1   # Gauss-Newton SQP iterations in the feedback phase, each after the first only while the step is
                    # sqp_step_tol or more (1: the real-time iteration, one QP a sample, whose further iterations are
                    # the advanced-step preparation's, after the input is out)
sqp_step_tol: 0.1   # the step (largest change of a planned input, in one sample's rate limits) below which no further
                    # iteration is made: in steady tracking the median step is 0.04-0.13, so most samples prepare once
sqp_step_stages: 5  # ... measured over the plan's first 5 stages (2 s; 0: the whole horizon). On tight courses most
                    # large steps were changes 6-24 stages ahead (median 17: the plan's end re-routed), which move
                    # the next inputs little; measured over the whole horizon they set off the advanced-step
                    # preparation in 39 % of the samples (README, "Manoeuvring": the random courses)
qp_solver: hpipm    # the real-time iteration's QP solver (kbctrl/mpc/qp.py; --qp): hpipm, osqp, daqp, qpoases, piqp,
                    # clarabel, proxqp. Measured in closed loop (README, "The QP solver"; 4 courses, ~1110 steps
                    # a solver, interleaved in one run): HPIPM (Riccati interior point, called directly,
                    # hot-started) has the shortest whole step (0.57 of OSQP's, 0.23 of daqp's) and solves
                    # exactly; OSQP stops at its tolerance; daqp (condensed) has a short feedback and a long
                    # preparation
hpipm_mode: speed   # HPIPM's interior point (speed_abs, speed, balance, robust). speed checks every residual
                    # against hpipm_eps at every iteration, which a hot start needs; speed_abs (the default
                    # before the hot start) stops on the duality measure alone: cold, 5 iterations a QP like
                    # speed mode, and its first input ten times further from the converged QP's (bench_qp.py)
hpipm_eps: 1.0e-6   # HPIPM's tolerance on each residual
hpipm_preparation_eps: 1.0e-4  # HPIPM's tolerance in the advanced-step preparation's QPs: their solutions
                    # are only the points the next QP is linearised at, and the feedback's QP is solved to hpipm_eps
                    # from the last of them (4 paper courses: those QPs' iterations 805 -> 669, the course times the
                    # same to 0.1 s)
hpipm_hot_start: true  # start each QP from the last solution's multipliers and slacks (clipped at hpipm_eps) and a
                    # zero step: the RTI's QP is in the step from a point that continues the last solution, so
                    # its multipliers are nearly the last ones. A hot solve that fails is redone cold at once.
                    # Measured on 1119 recorded paper-fidelity QPs (4 courses, one run): 1 iteration at the
                    # median (max 11) against 5 (max 11) cold, 0.14 against 0.57 ms a solve, the first input as
                    # close to the converged QP's (1.1e-4 against 9.4e-5 at worst); the 11 shipped courses in
                    # closed loop: 2.2 iterations a QP against 4.9 (paper), 3.0 against 5.2 (coupled), every
                    # course finished, the paper ones in the same times (to 0.4 s). When the plan shifts by a
                    # sample, the multipliers and slacks shift with it (stage k starts from stage k+1's): 4 courses,
                    # interior-point iterations a sample 2.39 -> 2.19 (paper), 4.02 -> 3.66 (coupled), their p99
                    # 17 -> 16 and 35.9 -> 32.4; with hpipm_preparation_eps too 2.07 (p99 14.9) and 2.97 (18.5)
qp_backoff: 0.01    # for osqp and proxqp (first-order: they stop at a tolerance), the QP's input bounds and rate
                    # limits drawn in by this fraction of one sample's rate limit, and by at least 2 osqp_eps, so
                    # their tolerance-level excursions stay inside the true bounds (the applied input is projected
                    # onto the true ones either way). Noisy tank campaign (40 runs): largest violation by the
                    # solver's own input 9.8e-4 without, 0 with 1 % alone but 1.0e-3 in x_br's rate (0.04 m per sample: 1 % is 4e-4 m) after inaccurate solves
osqp_eps: 1.0e-3    # OSQP absolute and relative tolerance: one real-time iteration is itself approximate, 1e-3 is ample
osqp_max_iter: 400
osqp_polish: false  # OSQP's solution polishing (an active-set refinement): off, it did not lower the solver's own
                    # bound violations measurably on the noisy tank runs (4 runs: max 4.7e-5 with, 9.1e-6 without)
ipopt_tol: 1.0e-8
ipopt_max_iter: 300
