"""The coupled fidelity term by term: what each addition to the paper's equations does.

The coupled fidelity adds five terms to the paper's decoupled surge, sway and yaw
equations (kbctrl.model.CoupledTerms, docs/model.md):

  coriolis        rigid-body and added-mass Coriolis and centripetal terms, with the
                  Munk moment (m_v - m_u) u v of a body moving at a drift angle;
  munk_reduction  that Munk moment times k_munk = 0.7 (viscous flow carries a fraction
                  of it); without coriolis it has nothing to act on;
  lift            the fin as a slender lifting surface on the keel: forces linear in u
                  (Y_uv, Y_ur, N_uv, N_ur);
  crossflow       cross-flow drag integrated in strips over hull and fin, in place of
                  Y_vv v|v| and N_rr r|r|;
  segment         the trailing segment's inflow includes the yaw rate, and its thrust
                  acts along its own line through the break point (lever l_te - x_br).

Rows: the paper fidelity; the coupled fidelity with no term on (which must equal
it: two codings of one physics); each term added alone to the paper equations;
all terms; and all terms minus each one. For every row, four measurements:

(a) the open-loop poles at straight cruise, f = 1, 2, 3 Hz: the eigenvalues of the
    exact Jacobian (kbctrl.design.linearize, CasADi's derivatives, no added damping) in
    sway and yaw. Surge decouples there (v = r = 0); heading adds a pole at 0.
(b) the fin held straight after a 0.01 rad/s yaw-rate nudge from straight cruise at
    2 Hz, simulated for 300 s: does the vessel return to a straight line, or settle
    in a spiral (its r and radius)?
(c) steady turns at 2 Hz for x_br = 6.7, 13.3, 20 % of L_fin and theta_end = 40, 45
    deg: the radius of the turn the vessel reaches from rest (steady_state), and
    whether a second, opposite turn exists: the vessel is started in the mirror image
    of (b)'s end state (for an unstable row: the fin-straight spiral to port), the
    starboard deflection applied for 200 s, and the end polished by Newton.
(d) the breaking-point optimum (kbctrl.breakpoint): the static (hover) yaw moment at
    theta_end = 30, 40, 45 deg, and the tightest steady turn.

All forces are quadratic in velocity, so every rate scales with V_wave = f lambda and
no radius depends on f; (a) shows the scaling, (b)-(d) are at 2 Hz.

Writes studies/out/coupled_terms/coupled_terms.csv, coupled_terms.md (the tables)
and coupled_terms.png, and prints the tables and what they show.
"""
import csv
import io
import math
from dataclasses import replace

import casadi as ca
import numpy as np

from kbctrl.breakpoint.optimise import optimise_breakpoint
from kbctrl.design.linearize import linearize, trim_straight
from kbctrl.io import atomic_write_text
from kbctrl.model.dynamics import NO_TERMS, TERM_NAMES, CoupledTerms, model_for, param_vector
from kbctrl.model.fin import alpha_from_theta_end
from kbctrl.model.geometry import fit_circle
from kbctrl.model.params import load_params
from kbctrl.plots.common import save, subplots
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import SteadyStateError, steady_state, velocity_residual

from _common import out_dir

POLE_F_HZ = (1.0, 2.0, 3.0)
F_HZ = 2.0                      # (b)-(d)
NUDGE_RAD_S = 0.01
T_NUDGE_S, T_OPPOSITE_S = 300.0, 200.0
TURN_CASES = ((1, 40.0), (2, 40.0), (3, 40.0), (1, 45.0), (2, 45.0), (3, 45.0))  # (ray gaps, theta_end deg)
OPT_THETAS_DEG = (30.0, 40.0, 45.0)
out = out_dir("coupled_terms")
params = load_params()
p = param_vector(params)
l_fin = params.l_fin_m
x_br0 = 2 * params.ray_spacing_m  # straight trim; at alpha = 0 x_br changes nothing (both segments see V - u)

ALL = CoupledTerms()
# (name, fidelity, terms, physical cause, shown beside the row in the tables)
ROWS = [
    ("paper", "paper", None,
     "the paper's equations: quadratic drag only, so no linear sway or yaw damping at straight cruise"),
    ("coupled, no terms", "coupled", NO_TERMS,
     "Fossen's matrix form with every term off: must equal the paper (a check)"),
    ("+ coriolis", "coupled", replace(NO_TERMS, coriolis=True),
     "full Munk moment (m_v - m_u) u v turns the bow away from the flow; centripetal m u r couples sway to yaw"),
    ("+ coriolis + munk_reduction", "coupled", replace(NO_TERMS, coriolis=True, munk_reduction=True),
     "the same with 0.7 of the Munk moment"),
    ("+ lift", "coupled", replace(NO_TERMS, lift=True),
     "fin lift: sway damping Y_uv and yaw damping N_ur, but its N_uv acts at the leading edge, 0.15 m ahead"),
    ("+ crossflow", "coupled", replace(NO_TERMS, crossflow=True),
     "strip drag adds the fin's yaw drag and the sway-yaw cross terms; zero slope at v = r = 0"),
    ("+ segment", "coupled", replace(NO_TERMS, segment=True),
     "lever l_te - x_br (shorter) and the segment's inflow sees r (yaw damping); nothing at alpha = 0"),
    ("coupled, all", "coupled", ALL, "all five"),
    ("all - coriolis", "coupled", replace(ALL, coriolis=False), "no Coriolis or Munk moment (munk_reduction idle)"),
    ("all - munk_reduction", "coupled", replace(ALL, munk_reduction=False), "the full potential-flow Munk moment"),
    ("all - lift", "coupled", replace(ALL, lift=False), "no fin lift"),
    ("all - crossflow", "coupled", replace(ALL, crossflow=False), "the paper's v|v|, r|r| drag"),
    ("all - segment", "coupled", replace(ALL, segment=False), "the paper's lever and inflow"),
]
NAMES = [r[0] for r in ROWS]


def alpha_of(k, theta_deg):
    return float(alpha_from_theta_end(math.radians(theta_deg), k * params.ray_spacing_m, params))


_newton_cache = {}


def polish(model, nu, a):
    """Newton on the model's own steady balance nu_dot(nu; a) = 0 from nu: (nu, residual)."""
    if model.key not in _newton_cache:
        res = velocity_residual(model)
        z = ca.SX.sym("nu", 3)
        q = ca.SX.sym("q", 3 + len(p))
        g = ca.Function("g", [z, q], [res(z, q[:3], q[3:])])
        _newton_cache[model.key] = (res, ca.rootfinder(f"ct_newton_{len(_newton_cache)}", "newton", g,
                                                       {"abstol": 1e-13, "max_iter": 60, "error_on_fail": False}))
    res, newton = _newton_cache[model.key]
    nu_p = np.asarray(newton(nu, np.r_[a, p])).ravel()
    err = float(np.abs(np.asarray(res(nu_p, a, p))).max())
    return nu_p, err


# --------------------------------------------------------------------------- measurements
results = []
for name, fidelity, terms, cause in ROWS:
    model = model_for(params, fidelity, terms)
    sim = Simulator(params, fidelity, terms)
    on = [] if terms is None else [t for t in TERM_NAMES if getattr(terms, t)]
    row = {"name": name, "fidelity": fidelity, "terms_on": "(paper)" if terms is None else "+".join(on) or "none",
           "cause": cause}

    # (a) Poles at straight cruise: the exact Jacobian in sway and yaw.
    for f in POLE_F_HZ:
        lin = linearize(params, trim_straight(params, f, x_br0, fidelity, terms), fidelity, terms, damping="none")
        A = lin.A
        assert np.abs(A[3, 4:6]).max() < 1e-12 and np.abs(A[4:6, 3]).max() < 1e-12  # surge decouples
        poles = np.linalg.eigvals(A[4:6, 4:6])
        poles = poles[np.lexsort((poles.imag, poles.real))]
        row[f"poles_{f:g}hz"] = poles
        row[f"surge_pole_{f:g}hz"] = A[3, 3]
        if f == F_HZ:
            row["u0_m_s"] = lin.trim.u0_m_s
            row["A_lat"] = A[4:6, 4:6].copy()

    # (b) Fin straight, 0.01 rad/s yaw-rate nudge from straight cruise.
    a_straight = np.array([F_HZ, x_br0, 0.0])
    u0 = row["u0_m_s"]
    nudge = sim.run([0, 0, 0, u0, 0, NUDGE_RAD_S], Schedule.constant(a_straight), T_NUDGE_S)
    nu_end = nudge.states[-1, 3:]
    r_30s_before = nudge.states[-1 - round(30.0 / sim.dt_s), 5]
    spiral = abs(nu_end[2]) > 1e-6 and abs(nu_end[2] - r_30s_before) < 1e-9  # turning, and r has settled
    row["nudge"] = nudge
    row["nudge_r_end"] = nu_end[2]
    row["nudge_dpsi_deg"] = math.degrees(nudge.states[-1, 2])
    if spiral:
        nu_s, err = polish(model, nu_end, a_straight)
        assert err < 1e-10 and abs(nu_s[2] - nu_end[2]) < 1e-8, (name, err)
        tail = nudge.t_s > T_NUDGE_S - 60.0
        row["nudge_outcome"] = "spiral"
        row["nudge_radius_m"] = math.hypot(nu_s[0], nu_s[1]) / abs(nu_s[2])
        row["nudge_radius_fit_m"] = fit_circle(nudge.states[tail, 0], nudge.states[tail, 1])[2]
        row["nudge_v_m_s"] = nu_s[1]
    else:
        row["nudge_outcome"] = "returns, exp." if abs(nu_end[2]) < 1e-9 else "returns, 1/t"
        row["nudge_radius_m"] = row["nudge_radius_fit_m"] = row["nudge_v_m_s"] = math.nan

    # (c) Steady turns: from rest (steady_state), and from the mirror image of (b)'s end state.
    mirror = np.r_[0.0, 0.0, 0.0, nu_end[0], -nu_end[1], -nu_end[2]]
    for k, theta in TURN_CASES:
        a = np.array([F_HZ, k * params.ray_spacing_m, alpha_of(k, theta)])
        try:
            st = steady_state(params, a, fidelity, terms)
            row[f"R_{k}_{theta:g}"], row[f"r_{k}_{theta:g}"] = st.turn_radius_m, st.r
        except SteadyStateError:
            row[f"R_{k}_{theta:g}"] = row[f"r_{k}_{theta:g}"] = math.nan
        end = sim.run(mirror, Schedule.constant(a), T_OPPOSITE_S).states[-1, 3:]
        nu_o, err = polish(model, end, a)
        if err < 1e-10:
            row[f"opp_r_{k}_{theta:g}"] = nu_o[2]
            row[f"opp_R_{k}_{theta:g}"] = math.hypot(nu_o[0], nu_o[1]) / abs(nu_o[2])
        else:
            row[f"opp_r_{k}_{theta:g}"] = row[f"opp_R_{k}_{theta:g}"] = math.nan

    # (d) Breaking-point optima.
    for theta in OPT_THETAS_DEG:
        hover = optimise_breakpoint(params, math.radians(theta), F_HZ, fidelity=fidelity, terms=terms)
        turn = optimise_breakpoint(params, math.radians(theta), F_HZ, "turn-radius", fidelity=fidelity, terms=terms)
        row[f"hover_opt_{theta:g}"] = hover.xbr_frac
        row[f"hover_M_{theta:g}"] = hover.value
        row[f"turn_opt_{theta:g}"] = turn.xbr_frac
        row[f"turn_R_{theta:g}"] = turn.value
        row[f"turn_ray_{theta:g}"] = turn.best_ray_index
        if theta == 40.0:
            row["turn_grid"] = turn
    results.append(row)
by = {r["name"]: r for r in results}


# --------------------------------------------------------------------------- tables
def num(x):
    """+0.123, or 0 for anything that rounds to zero (no -0.000)."""
    return "0" if abs(x) < 5e-4 else f"{x:+.3f}"


def pole_text(poles):
    z = poles
    if abs(z[0].imag) > 1e-9:
        return f"{num(z[0].real)} +- {abs(z[0].imag):.3f}j"
    return f"{num(z[0].real)}, {num(z[1].real)}"


def opposite_text(row):
    """How the turns started from the opposite (port) side ended."""
    port = [(k, th) for k, th in TURN_CASES if row[f"opp_r_{k}_{th:g}"] < 0]
    lost = [(k, th) for k, th in TURN_CASES if not np.isfinite(row[f"opp_r_{k}_{th:g}"])]
    if lost:
        return f"{len(lost)} case(s) not settled after {T_OPPOSITE_S:g} s"
    if not port:
        return "none: every start turns to starboard"
    radii = [row[f"opp_R_{k}_{th:g}"] for k, th in port]
    which = ", ".join(f"{100 * k * params.ray_spacing_m / l_fin:.1f}/{th:g}" for k, th in port)
    span = f"{radii[0]:.3f}" if len(radii) == 1 else f"{min(radii):.3f}-{max(radii):.3f}"
    return f"port kept at {which} (R {span} m)"


def radius_text(row, k, th):
    """The from-rest radius; marked "port" in the unexpected case that the vessel turned against the fin."""
    radius, r = row[f"R_{k}_{th:g}"], row[f"r_{k}_{th:g}"]
    if not np.isfinite(radius):
        return "none found"
    return f"{radius:.3f}" + (" (port)" if r < 0 else "")


tables = {
    "(a) sway-yaw poles at straight cruise, 1/s (exact Jacobian; surge pole and heading's 0 left out)":
        (["row", "f = 1 Hz", "f = 2 Hz", "f = 3 Hz", "cause"],
         [[r["name"], *(pole_text(r[f"poles_{f:g}hz"]) for f in POLE_F_HZ), r["cause"]] for r in results]),
    f"(b) fin straight after a {NUDGE_RAD_S:g} rad/s yaw-rate nudge, f = {F_HZ:g} Hz, {T_NUDGE_S:g} s":
        (["row", "outcome", "r at end [rad/s]", "heading turned [deg]", "radius [m] (speed/r; circle fit)"],
         [[r["name"], r["nudge_outcome"], f"{r['nudge_r_end']:.4g}" if abs(r['nudge_r_end']) > 1e-9 else "0",
           f"{r['nudge_dpsi_deg']:.1f}",
           "-" if r["nudge_outcome"] != "spiral" else f"{r['nudge_radius_m']:.3f}; {r['nudge_radius_fit_m']:.3f}"]
          for r in results]),
    f"(c) steady turning radius [m], f = {F_HZ:g} Hz, starboard (the deflection's side), from rest":
        (["row", *(f"{100 * k * params.ray_spacing_m / l_fin:.1f} %, {th:g} deg" for k, th in TURN_CASES),
          "opposite turn kept from the port spiral (x_br %/theta_end deg)"],
         [[r["name"], *(radius_text(r, k, th) for k, th in TURN_CASES), opposite_text(r)] for r in results]),
    f"(d) breaking-point optimum x_br / L_fin [%], f = {F_HZ:g} Hz":
        (["row", *(f"hover {th:g} deg" for th in OPT_THETAS_DEG),
          *(f"tightest turn {th:g} deg: % (R m)" for th in OPT_THETAS_DEG)],
         [[r["name"], *(f"{100 * r[f'hover_opt_{th:g}']:.2f}" for th in OPT_THETAS_DEG),
           *(f"{100 * r[f'turn_opt_{th:g}']:.2f} ({r[f'turn_R_{th:g}']:.3f})" for th in OPT_THETAS_DEG)]
          for r in results]),
}


def markdown(title, header, body):
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def plain(title, header, body):
    widths = [max(len(str(c)) for c in col) for col in zip(header, *body)]
    widths[-1] = min(widths[-1], 200)

    def fmt_row(cells):
        return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([title, fmt_row(header), fmt_row(["-" * w for w in widths]), *map(fmt_row, body)])


md = ["# The coupled fidelity term by term", "",
      (f"Default config; straight trim at x_br = {100 * x_br0 / l_fin:.1f} % L_fin; written by "
       "studies/coupled_terms.py."), ""]
md += [markdown(t, h, b) for t, (h, b) in tables.items()]
atomic_write_text(out / "coupled_terms.md", "\n".join(md))

# The CSV: one line per row; each column (key in the row's record, header with its unit).
columns = [("name", "row"), ("fidelity", "fidelity"), ("terms_on", "terms_on"), ("u0_m_s", "u0_m_s")]
for f in POLE_F_HZ:
    columns += [(f"pole{i}_{f:g}hz_{part}", f"pole{i}_{part}_1_s_f{f:g}hz") for i in (1, 2) for part in ("re", "im")]
    columns += [(f"surge_pole_{f:g}hz", f"surge_pole_1_s_f{f:g}hz")]
columns += [("a_vv", "dvdot_dv_1_s"), ("a_vr", "dvdot_dr_m_s"), ("a_rv", "drdot_dv_1_m_s"), ("a_rr", "drdot_dr_1_s"),
            ("nudge_outcome", "nudge_outcome"), ("nudge_r_end", "nudge_r_end_rad_s"),
            ("nudge_dpsi_deg", "nudge_heading_turned_deg"), ("nudge_radius_m", "nudge_radius_m"),
            ("nudge_radius_fit_m", "nudge_radius_fit_m"), ("nudge_v_m_s", "nudge_v_m_s")]
for k, th in TURN_CASES:
    case = f"xbr{k}rays_theta{th:g}"
    columns += [(f"R_{k}_{th:g}", f"turn_radius_m_{case}"), (f"r_{k}_{th:g}", f"turn_r_rad_s_{case}"),
                (f"opp_R_{k}_{th:g}", f"from_port_radius_m_{case}"), (f"opp_r_{k}_{th:g}", f"from_port_r_rad_s_{case}")]
for th in OPT_THETAS_DEG:
    columns += [(f"hover_opt_{th:g}", f"hover_opt_xbr_frac_theta{th:g}"),
                (f"hover_M_{th:g}", f"hover_opt_m_yaw_Nm_theta{th:g}"),
                (f"turn_opt_{th:g}", f"turn_opt_xbr_frac_theta{th:g}"),
                (f"turn_R_{th:g}", f"turn_opt_radius_m_theta{th:g}"),
                (f"turn_ray_{th:g}", f"turn_best_ray_theta{th:g}")]
buf = io.StringIO()
w = csv.writer(buf, lineterminator="\n")
w.writerow([header for _, header in columns])
for r in results:
    flat = dict(r)
    for f in POLE_F_HZ:
        for i, z in enumerate(r[f"poles_{f:g}hz"], start=1):
            flat[f"pole{i}_{f:g}hz_re"], flat[f"pole{i}_{f:g}hz_im"] = z.real, z.imag
    (flat["a_vv"], flat["a_vr"]), (flat["a_rv"], flat["a_rr"]) = r["A_lat"]
    w.writerow([flat[k] if isinstance(flat[k], str) else f"{float(flat[k]):.10g}" for k, _ in columns])
atomic_write_text(out / "coupled_terms.csv", buf.getvalue())

# --------------------------------------------------------------------------- figure
fig, axes = subplots(2, 2, figsize=(15, 12))
ypos = np.arange(len(results))[::-1]
ax = axes[0, 0]
for y, r in zip(ypos, results):
    z = r[f"poles_{F_HZ:g}hz"]
    colours = ["tab:red" if x.real > 1e-9 else "tab:blue" for x in z]
    ax.scatter(z.real, [y, y], c=colours, zorder=3)
    if abs(z[0].imag) > 1e-9:
        ax.annotate(f"+-{abs(z[0].imag):.2f}j", (z[0].real, y), xytext=(6, 4), textcoords="offset points", fontsize=7)
ax.axvline(0, color="k", lw=0.8)
ax.set_yticks(ypos, NAMES)
ax.set_xlabel("real part of the sway-yaw poles [1/s] (red: unstable)")
ax.set_title(f"A. Open-loop poles at straight cruise, f = {F_HZ:g} Hz (scale with f)")

ax = axes[0, 1]
for name, style in (("paper", "k-"), ("+ coriolis + munk_reduction", "C3--"), ("+ lift", "C0--"),
                    ("+ crossflow", "C2--"), ("+ segment", "C1--"), ("coupled, all", "C3-"),
                    ("all - lift", "C4:"), ("all - crossflow", "C5:")):
    g = by[name]["turn_grid"]
    ok = np.isfinite(g.grid_values)
    ax.semilogy(100 * g.grid_x_br_m[ok] / l_fin, g.grid_values[ok], style, label=name)
ax.set_xlim(0, 45)
ax.set_ylim(0.25, 30)
ticks = [0.3, 0.5, 1, 2, 3, 5, 10, 20]
ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
ax.minorticks_off()
ax.set_xlabel("breaking point x_br / L_fin [%]")
ax.set_ylabel("steady turning radius [m] (log)")
ax.set_title(f"B. Steady starboard turn at theta_end = 40 deg, f = {F_HZ:g} Hz")
ax.legend(fontsize=8, loc="upper left", ncol=2)

ax = axes[1, 0]
sch_turn = Schedule((0.0, 10.0), ((F_HZ, params.ray_spacing_m, 0.0), (F_HZ, params.ray_spacing_m, alpha_of(1, 40))))
for name, colour in (("paper", "k"), ("coupled, all", "C3")):
    _, fid, terms, _ = ROWS[NAMES.index(name)]
    nud = by[name]["nudge"]
    keep = nud.t_s <= 40.0
    ax.plot(nud.states[keep, 1], nud.states[keep, 0], color=colour, ls="--",
            label=f"{name}: fin straight, {NUDGE_RAD_S:g} rad/s nudge at the origin (40 s)")
    turn = Simulator(params, fid, terms).run(np.zeros(6), sch_turn, 60.0)
    ax.plot(turn.states[:, 1], turn.states[:, 0], color=colour,
            label=f"{name}: from rest, straight 10 s, then 6.7 % L_fin at 40 deg (60 s)")
ax.plot([0], [0], "ko", ms=4, label="start")
ax.set_xlabel("east y [m]")
ax.set_ylabel("north x [m]")
ax.set_aspect("equal", adjustable="datalim")
ax.set_title(f"C. Paths, paper against coupled, f = {F_HZ:g} Hz")
ax.legend(fontsize=8, loc="upper left")

ax = axes[1, 1]
for y, r in zip(ypos, results):
    ax.plot(100 * r["hover_opt_40"], y, "s", mfc="none", color="k")
    ax.plot(100 * r["turn_opt_40"], y, "o", color="C3")
    ax.annotate(f"R {r['turn_R_40']:.2f} m", (100 * r["turn_opt_40"], y), xytext=(6, -3),
                textcoords="offset points", fontsize=7)
ax.plot([], [], "s", mfc="none", color="k", label="static (hover) yaw-moment optimum")
ax.plot([], [], "o", color="C3", label="tightest-turn optimum (radius beside)")
ax.axvspan(13, 20, color="0.5", alpha=0.15, label="paper: 13-20 % L_fin")
ax.set_yticks(ypos, NAMES)
ax.set_xlim(0, 32)
ax.set_xlabel("optimum breaking point x_br / L_fin [%]")
ax.set_title(f"D. Breaking-point optima at theta_end = 40 deg, f = {F_HZ:g} Hz")
ax.legend(fontsize=8, loc="center right")
save(fig, out / "coupled_terms.png")

# --------------------------------------------------------------------------- findings
for title, (header, body) in tables.items():
    print(plain(title, header[:-1] if header[-1] == "cause" else header, [b[:-1] if header[-1] == "cause" else b
                                                                          for b in body]))
    print()

paper, none, allr = by["paper"], by["coupled, no terms"], by["coupled, all"]
same = max(max(np.abs(paper[f"poles_{f:g}hz"] - none[f"poles_{f:g}hz"]).max() for f in POLE_F_HZ),
           max(abs(paper[f"R_{k}_{th:g}"] - none[f"R_{k}_{th:g}"]) for k, th in TURN_CASES),
           max(abs(paper[f"{q}_{th:g}"] - none[f"{q}_{th:g}"]) for th in OPT_THETAS_DEG
               for q in ("hover_opt", "turn_opt", "turn_R")))
print("What the rows show:")
print(f"  'coupled, no terms' equals 'paper': largest difference over poles, radii and optima {same:.1e}.")
moved = [r["name"] for r in results[2:7]
         if np.abs(r[f"poles_{F_HZ:g}hz"] - paper[f"poles_{F_HZ:g}hz"]).max() > 1e-9]
print(f"  Of the single terms only {'; '.join(moved)} move the straight-cruise poles: cross-flow drag has zero "
      f"slope at v = r = 0, and the segment term acts through sin(alpha) = 0.")
ratios = [allr[f"poles_{f:g}hz"].real.max() / f for f in POLE_F_HZ]
print(f"  The poles scale with f: the unstable pole over f is {', '.join(f'{x:.4f}' for x in ratios)} 1/s per Hz at "
      f"1, 2, 3 Hz (all forces quadratic in velocity).")
(avv, avr), (arv, arr) = allr["A_lat"]
munk, lift = by["+ coriolis + munk_reduction"]["A_lat"], by["+ lift"]["A_lat"]
assert np.allclose(munk + lift, allr["A_lat"], atol=1e-12)  # the terms add in the linearisation (same trim u0)
print(f"  Anatomy at {F_HZ:g} Hz: the lateral Jacobian of 'coupled, all' is the sum of the Coriolis (k_munk) and "
      f"lift rows' (checked). Yaw from sway dr'/dv = {arv:+.3f} 1/(m s) = Munk {munk[1, 0]:+.3f} + lift "
      f"{lift[1, 0]:+.3f}: both turn the bow away from the flow (the lift acts at the fin's leading edge, "
      f"{params.l_fin_m - params.l_te_m:.2f} m ahead of the centre of gravity). Sway from yaw dv'/dr = {avr:+.3f} "
      f"m/s = centripetal {munk[0, 1]:+.3f} + lift {lift[0, 1]:+.3f}: a turn drives the vessel outward, which "
      f"sets up the drift the moments feed on. Damping dv'/dv = {avv:+.3f} (Coriolis {num(munk[0, 0])}, lift "
      f"{lift[0, 0]:+.3f}) and dr'/dr = {arr:+.3f} 1/s (Coriolis {num(munk[1, 1])}, lift {lift[1, 1]:+.3f}). "
      f"det = {avv * arr:+.4f} - ({avr * arv:+.4f}) = {avv * arr - avr * arv:+.4f} 1/s^2 < 0: a saddle, pole "
      f"{allr[f'poles_{F_HZ:g}hz'].real.max():+.3f} 1/s. With the lift alone dv'/dr = {lift[0, 1]:+.3f} has the "
      f"other sign and det = {lift[0, 0] * lift[1, 1] - lift[0, 1] * lift[1, 0]:+.4f} > 0: stable.")
print(f"  The Munk moment alone makes the vessel unstable ({pole_text(by['+ coriolis'][f'poles_{F_HZ:g}hz'])} 1/s, "
      f"{pole_text(by['+ coriolis + munk_reduction'][f'poles_{F_HZ:g}hz'])} with k_munk); the fin's lift alone is "
      f"stable ({pole_text(by['+ lift'][f'poles_{F_HZ:g}hz'])}) and together they leave "
      f"{pole_text(allr[f'poles_{F_HZ:g}hz'])}. Without coriolis the coupled vessel is stable "
      f"({pole_text(by['all - coriolis'][f'poles_{F_HZ:g}hz'])}); without the Munk reduction more unstable "
      f"({pole_text(by['all - munk_reduction'][f'poles_{F_HZ:g}hz'])}).")
spirals = [r for r in results if r["nudge_outcome"] == "spiral"]
n_rr = float(model_for(params).coefficients(p)[3])
i_yaw = params.i_z_kg_m2 * (1 + params.a_yaw)
r_hand = NUDGE_RAD_S / (1 + NUDGE_RAD_S * n_rr / i_yaw * T_NUDGE_S)
print(f"  Fin straight, nudged: {len(spirals)} rows settle in a spiral ({'; '.join(r['name'] for r in spirals)}); "
      f"the others return. Coupled all: r = {allr['nudge_r_end']:.4f} rad/s, v = {allr['nudge_v_m_s']:+.4f} m/s, "
      f"radius {allr['nudge_radius_m']:.3f} m (speed/r; circle fit {allr['nudge_radius_fit_m']:.3f} m), either "
      f"side by symmetry. The paper's vessel returns only as 1/t (quadratic yaw drag, I_z' r' = -N_rr r|r|): "
      f"r = {paper['nudge_r_end']:.5f} rad/s after {T_NUDGE_S:g} s (by hand r0 / (1 + r0 N_rr t / I_z') = "
      f"{r_hand:.5f}), heading turned {paper['nudge_dpsi_deg']:.1f} deg and still turning; with the fin's lift "
      f"it returns exponentially (heading turned {by['+ lift']['nudge_dpsi_deg']:.1f} deg).")
radii = [allr[f"R_{k}_{th:g}"] for k, th in TURN_CASES]
pradii = [paper[f"R_{k}_{th:g}"] for k, th in TURN_CASES]
print(f"  Steady turns at full deflection: coupled all {min(radii):.3f}-{max(radii):.3f} m, nearly independent of "
      f"x_br; paper {min(pradii):.3f}-{max(pradii):.3f} m. Started in its fin-straight port spiral, coupled all "
      + ("ends in the starboard turn in every case: a full deflection pulls the vessel out of the spiral into "
         "the opposite turn." if "port kept" not in opposite_text(allr)
         else f"keeps a port turn: {opposite_text(allr)}."))
bistable = [r["name"] for r in results if "port kept" in opposite_text(r)]
tighter = [r["name"] for r in spirals if r["nudge_radius_m"] < allr["nudge_radius_m"] - 1e-6]
print(f"  Bistable (a full starboard deflection can leave the vessel in a port turn): "
      f"{'; '.join(bistable) if bistable else 'none'}"
      + (": exactly the rows whose fin-straight spiral is tighter than coupled all's (b), where the Munk moment "
         "holds the spiral against the damping more strongly than the fin's moment can undo."
         if set(tighter) == set(bistable) else f"; rows with a tighter fin-straight spiral than coupled all's: "
                                               f"{'; '.join(tighter)}."))
st1, st3 = (steady_state(params, (f, params.ray_spacing_m, alpha_of(1, 40)), "coupled") for f in (1.0, 3.0))
print(f"  Radii do not depend on f: coupled all at 6.7 %/40 deg, {st1.turn_radius_m:.4f} m at 1 Hz and "
      f"{st3.turn_radius_m:.4f} m at 3 Hz (r = {st1.r:.4f} and {st3.r:.4f} rad/s).")
r1 = [by[n][f"R_1_{40:g}"] for n in ("+ coriolis", "+ coriolis + munk_reduction")]
print(f"  The Munk moment alone turns tightest ({r1[0]:.3f} m, {r1[1]:.3f} m with k_munk, at 6.7 %/40 deg); the "
      f"lift alone turns widest ({by['+ lift']['R_1_40']:.3f} m: its yaw damping), cross-flow "
      f"{by['+ crossflow']['R_1_40']:.3f} m (the fin's yaw drag), segment {by['+ segment']['R_1_40']:.3f} m "
      f"(shorter lever, inflow damping).")
print("  Static optimum: only the segment term moves it (the other terms do not enter the fin's thrust): "
      + ", ".join(f"{th:g} deg {100 * paper[f'hover_opt_{th:g}']:.2f} -> {100 * allr[f'hover_opt_{th:g}']:.2f} %"
                  for th in OPT_THETAS_DEG)
      + ", because the lever l_te - x_br falls twice as fast with x_br as l_te - x_br / 2.")
opt_all = ", ".join(f"{100 * allr['turn_opt_' + format(th, 'g')]:.2f} %" for th in OPT_THETAS_DEG)
rad_all = ", ".join(f"{allr['turn_R_' + format(th, 'g')]:.3f}" for th in OPT_THETAS_DEG)
opt_paper = ", ".join(f"{100 * paper['turn_opt_' + format(th, 'g')]:.2f} %" for th in OPT_THETAS_DEG)
far = [r for r in results if r["turn_opt_40"] > 0.12]
print(f"  Tightest turn: coupled all at {opt_all} (radius {rad_all} m) for theta_end = 30, 40, 45 deg, ray "
      f"{allr['turn_ray_40']} best, near the paper's {opt_paper}; the radius hardly varies with x_br (panel B). "
      f"Only {'; '.join(r['name'] for r in far)} put it at "
      f"{100 * min(r['turn_opt_40'] for r in far):.1f}-{100 * max(r['turn_opt_40'] for r in far):.1f} % (40 deg): "
      f"there the Munk-driven spiral sets the turn and the radius hardly depends on x_br (table (c)).")
print(f"wrote {out}/coupled_terms.csv, coupled_terms.md, coupled_terms.png")
