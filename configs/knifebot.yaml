# The Knifebot: every parameter of the 3-DOF model (docs/model.md states the equations).
# Each entry has its value, its unit and its source. ESTIMATE marks a value the
# paper does not state; change it here, never in code.

# Hull and fin geometry
l_hull:  {value: 0.462, unit: m, source: "paper: hull length"}
w_hull:  {value: 0.077, unit: m, source: "paper: hull width"}
h_hull:  {value: 0.125, unit: m, source: "paper: hull height"}
l_fin:   {value: 0.300, unit: m, source: "paper: fin length"}
h_fin:   {value: 0.070, unit: m, source: "paper: fin height"}
n_rays:  {value: 16, unit: count, source: "paper: 16 rays evenly spaced on 300 mm (15 gaps of 20 mm)"}
l_te:    {value: 0.150, unit: m, source: "ESTIMATE: centre of gravity (midship) to the fin's trailing edge; fin centred on midship"}
h_ref:   {value: 0.035, unit: m, source: "paper: H_fin / 2, the fin's mid-height line whose deflection defines alpha"}

# Fin kinematics and actuator limits
theta:         {value: 30.0, unit: deg, source: "robot firmware sine tables: 35 mm = 70 mm x sin 30 deg"}
wavelength:    {value: 0.15, unit: m, source: "paper and firmware: 0.15 m default (0.30 m also tested)"}
f_max:         {value: 3.0, unit: Hz, source: "paper: wave frequencies 0.5 to 3 Hz tested"}
theta_end_max: {value: 45.0, unit: deg, source: "paper Fig. 8: largest mean deflection of the last ray used"}

# Fluid, thrust and drag
rho:       {value: 1000.0, unit: kg/m^3, source: "paper"}
# c_t and c_d_surge may carry a measured table in place of the constant (the model then
# interpolates it smoothly, PCHIP, held constant outside the points, and scales it by
# the parameter over `value`, so a perturbed plant or a fit scales the whole table):
#   c_t:       {value: 0.5, unit: "-", source: ..., table: {v_wave_per_l_fin: [0.25, 0.5, 1.0, 2.0], c_t: [0.45, 0.44, 0.42, 0.30]}}
#   c_d_surge: {value: 0.86, unit: "-", source: ..., table: {re: [2.0e4, 1.0e5, 3.5e5], c_d: [0.8, 0.6, 0.5], nu_m2_s: 1.0e-6}}
# (Re = |u| L_hull / nu; the paper's Fig. 3 and Fig. 4 give such data.)
c_t:       {value: 0.5, unit: "-", source: "paper: simulations (measured 0.40-0.45 below V_wave = 1 L_fin/s)"}
c_d_surge: {value: 0.86, unit: "-", source: "paper: simulations (measured 0.5-0.8 over Re 2e4-3.5e5)"}
c_dc:      {value: 0.86, unit: "-", source: "paper: hull cross-flow, 'as a cylinder'"}
c_d_fin:   {value: 1.0, unit: "-", source: "paper: fin drag coefficient in sway"}

# Mass and inertia
mass:    {value: 2.6, unit: kg, source: "ESTIMATE: neutrally buoyant, displaced volume between the inscribed ellipsoid (2.33 L) and the elliptic cylinder (3.49 L)"}
i_z:     {value: 0.0475, unit: kg m^2, source: "ESTIMATE: box, m (L_hull^2 + W_hull^2) / 12"}
# Added masses: the hull as the prolate spheroid of its length and equivalent diameter
# D = sqrt(W_hull H_hull) = 0.0981 m (L/D = 4.7), neutrally buoyant, so its displaced
# mass is m (Lamb, Hydrodynamics, sec. 373; Newman, Marine Hydrodynamics, ch. 4).
a_surge: {value: 0.065, unit: "-", source: "ESTIMATE: Lamb's k1 = 0.065 for a prolate spheroid of L/D = 4.7: m_u = k1 m"}
a_sway:  {value: 0.885, unit: "-", source: "ESTIMATE: Lamb's k2 = 0.885 for a prolate spheroid of L/D = 4.7: m_v = k2 m"}
a_yaw:   {value: 0.4129, unit: "-", source: "ESTIMATE: Lamb's k' = 0.676 times the displaced spheroid's moment of inertia m (a^2 + b^2) / 5, a = L_hull/2 = 0.231 m, b = D/2 = 0.0490 m: N_rdot = 0.676 x 2.6 x 0.05577 / 5 = 0.01961 kg m^2 = 0.4129 I_z"}

# Coupled fidelity only (the paper fidelity ignores these).
k_munk: {value: 0.7, unit: "-", source: "ESTIMATE: viscous reduction of the potential-flow Munk moment; bodies at small incidence carry a fraction of it once the flow separates aft (Hoerner and Borst, Fluid-Dynamic Lift, 1985; Allen and Perkins, NACA Report 1048, 1951); 0.7 is mid-range, not measured on this hull"}
k_lift: {value: 1.0, unit: "-", source: "slender-body theory (Newman, Marine Hydrodynamics, 1977, sec. 7; Jones, NACA Report 835, 1946): the fin of height H_fin on the hull, the hull a reflection plane, has sectional sway added mass rho pi H_fin^2 / 2; 1.0 = theory, not measured"}

# Measured mean electrical power of the robot, interpolated in f at the
# configured wavelength (linear in f and in wavelength; 0 W at f = 0).
power:
  unit: W
  source: "the robot's own analysis data (mean electrical power at each f and wavelength)"
  f_hz: [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
  wavelength_m: [0.15, 0.30]
  power_w:
    - [0.256, 0.472, 0.785, 1.229, 1.729, 2.260]
    - [0.281, 0.586, 1.168, 1.705, 2.153, 2.535]
