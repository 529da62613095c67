"""``python -m kbctrl.sim``: straight swimming from rest, then a turn (the paper's Fig. 7 and 8 run).

The vessel swims straight at ``--f`` from rest (or from ``--init``); from
``--turn-at`` on, the trailing segment of length ``--xbr-frac`` x L_fin is
deflected to ``--theta-end`` (the last ray's mean angle, alpha from the fin's
geometry, docs/model.md) or directly to ``--alpha-deg``. Prints a short
summary; ``--json``, ``--csv`` and ``--plot`` write the results.

``--current N,E`` is a uniform water current in m/s (NED: north, east).
``--init x,y,psi,u,v,r`` is the initial state (m, m, rad, m/s, m/s, rad/s;
default zeros): position and heading, and the body velocities over ground, as
the state is everywhere in kbctrl. So with a current, the default start (at
rest over ground) moves through the water at minus the current.

The model's forces depend on the velocity through the water only, so a
uniform current leaves the motion through the water unchanged: the steady
state (``steady``, ``turn_radius_m``) is the still-water one and holds through
the water in any uniform current; the ground track is the water track plus
``c t``. The summary says so (``steady_frame: "water"``) and gives the final
state both over ground (``final``) and through the water
(``final_through_water``: position minus ``c t``, body velocity minus the
current).
"""
from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.dynamics import STATE_NAMES
from kbctrl.model.fin import alpha_from_theta_end, coupling_excess, theta_end_from_alpha
from kbctrl.model.params import load_params
from kbctrl.options import add_config, add_fidelity, add_outputs, check_writable, plot_folder
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import steady_state

VECTOR_OPTIONS = {
    # option: (component names, what they are)
    "--current": (("N", "E"), "the uniform current north, east in m/s"),
    "--init": (STATE_NAMES, "the initial state x, y (m), psi (rad), u, v (m/s), r (rad/s)"),
}


def _join_vector_values(argv: list[str]) -> list[str]:
    """``--current -0.1,0`` -> ``--current=-0.1,0``: argparse would take "-0.1,0" for an option."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok in VECTOR_OPTIONS and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
        else:
            out.append(tok)
            i += 1
    return out


def parse_vector(option: str, text: str) -> tuple[float, ...]:
    """The comma-separated numbers of ``option`` (``--current`` or ``--init``), checked; UserError otherwise."""
    names, what = VECTOR_OPTIONS[option]
    expected = f"{len(names)} comma-separated finite numbers {','.join(names)} ({what})"
    parts = text.split(",")
    if len(parts) != len(names):
        raise UserError(f"{option} expects {expected}; got {len(parts)} value(s) in {text!r}")
    try:
        values = tuple(float(x) for x in parts)
    except ValueError:
        raise UserError(f"{option} expects {expected}; got {text!r}") from None
    if not all(math.isfinite(x) for x in values):
        raise UserError(f"{option} expects {expected}; got a non-finite value in {text!r}")
    return values


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    argv = _join_vector_values(list(sys.argv[1:] if argv is None else argv))
    ap = ArgumentParser(prog="python -m kbctrl.sim", description=__doc__.splitlines()[0])
    ap.add_argument("--f", type=float, default=2.0, help="wave frequency in Hz (negative: reversed wave); default 2")
    ap.add_argument("--turn-at", type=float, default=10.0, help="time of the deflection in s; default 10")
    ap.add_argument("--xbr-frac", type=float, default=0.133,
                    help="trailing-segment length as a fraction of L_fin; default 0.133")
    turn = ap.add_mutually_exclusive_group()
    turn.add_argument("--theta-end", type=float,
                      help="mean deflection of the last ray in deg (sign: + turns to starboard)")
    turn.add_argument("--alpha-deg", type=float, help="trailing-segment angle alpha in deg, instead of --theta-end")
    ap.add_argument("--t-end", type=float, default=60.0, help="simulated time in s; default 60")
    add_config(ap)
    add_fidelity(ap)
    ap.add_argument("--current", metavar="N,E", default="0,0",
                    help="uniform water current in m/s, north and east (NED); default 0,0")
    ap.add_argument("--init", metavar="x,y,psi,u,v,r", default="0,0,0,0,0,0",
                    help="initial state: position (m), heading (rad), body velocities over ground (m/s, m/s, "
                         "rad/s); default zeros (at rest)")
    add_outputs(ap, plot_dir_alias=True)
    ap.add_argument("--csv", type=Path, metavar="PATH", help="also write the time series CSV here")
    return ap.parse_args(argv)


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise UserError(f"{name} must be a finite number, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    plot_dir = plot_folder(args, "sim")
    check_writable(args.out, "--out", folder=True)
    check_writable(plot_dir, "--plot", folder=True)
    check_writable(args.json, "--json")
    check_writable(args.csv, "--csv")
    current = parse_vector("--current", args.current)
    init = parse_vector("--init", args.init)
    params = load_params(args.config)
    for name in ("f", "turn_at", "xbr_frac", "t_end"):
        _finite("--" + name.replace("_", "-"), getattr(args, name))
    if abs(args.f) > params.f_max_hz:
        raise UserError(f"--f {args.f:g} Hz is beyond the configured limit f_max = {params.f_max_hz:g} Hz")
    if not args.t_end > 0:
        raise UserError(f"--t-end must be positive, got {args.t_end:g}")
    if not 0 < args.xbr_frac <= 1:
        raise UserError(f"--xbr-frac must lie in (0, 1], got {args.xbr_frac:g}")
    x_br = args.xbr_frac * params.l_fin_m
    theta_max_deg = math.degrees(params.theta_end_max_rad)
    turning = args.theta_end is not None or args.alpha_deg is not None
    if turning and not 0 <= args.turn_at < args.t_end:
        raise UserError(f"--turn-at must lie in [0, t-end = {args.t_end:g}) s, got {args.turn_at:g}")
    if args.theta_end is not None:
        _finite("--theta-end", args.theta_end)
        if not 0 < abs(args.theta_end) <= theta_max_deg:
            raise UserError(f"--theta-end must satisfy 0 < |theta_end| <= theta_end_max = {theta_max_deg:g} deg, "
                            f"got {args.theta_end:g}")
        alpha = float(alpha_from_theta_end(math.radians(args.theta_end), x_br, params))
    elif args.alpha_deg is not None:
        _finite("--alpha-deg", args.alpha_deg)
        if not abs(args.alpha_deg) < 90:
            raise UserError(f"--alpha-deg must lie in (-90, 90), got {args.alpha_deg:g}")
        alpha = math.radians(args.alpha_deg)
        if coupling_excess(x_br, alpha, params) > 1e-12:
            raise UserError(f"--alpha-deg {args.alpha_deg:g} at x_br = {x_br:.4g} m needs theta_end beyond "
                            f"theta_end_max = {theta_max_deg:g} deg (x_br |tan alpha| <= h_ref sin theta_end_max)")
    else:
        alpha = 0.0
    theta_end_deg = math.degrees(float(theta_end_from_alpha(alpha, x_br, params))) if turning else 0.0

    straight = (args.f, x_br, 0.0)
    turned = (args.f, x_br, alpha)
    if turning and args.turn_at > 0:
        schedule = Schedule((0.0, args.turn_at), (straight, turned))
    else:
        schedule = Schedule.constant(turned)
    sim = Simulator(params, fidelity=args.fidelity, current=current)
    res = sim.run(np.asarray(init), schedule, args.t_end)
    # Through the water the steady state is the still-water one, in any uniform current.
    steady = steady_state(params, turned, fidelity=args.fidelity)
    radius = steady.turn_radius_m if turning else None
    water = through_water(res.final, current, float(res.t_s[-1]))

    summary = {
        **res.summary(),
        "config": str(args.config),
        "f_hz": args.f,
        "x_br_m": x_br,
        "xbr_frac": args.xbr_frac,
        "alpha_rad": alpha,
        "theta_end_deg": theta_end_deg,
        "turn_at_s": args.turn_at if turning else None,
        "current_m_s": {"north": current[0], "east": current[1]},
        "init": dict(zip(STATE_NAMES, init)),
        "final_through_water": water,
        "steady_frame": "water",
        "steady": steady.as_dict(),
        "turn_radius_m": radius,
    }
    if not args.quiet:
        _print_summary(args, params, res, init, current, steady, water, radius, turning, x_br, alpha, theta_end_deg)
    if args.out:
        write_json(args.out / "summary.json", summary)
        res.to_csv(args.out / "trajectory.csv")
    if args.json:
        write_json(args.json, summary)
    if args.csv:
        res.to_csv(args.csv)
    if plot_dir is not None:
        from kbctrl.plots.common import plot_paths, plot_timeseries
        label = f"x_br {100 * args.xbr_frac:.1f} % L_fin, theta_end {theta_end_deg:.0f} deg" if turning else "straight"
        plot_timeseries([res], [label], plot_dir / "timeseries.png", mark_t_s=args.turn_at if turning else None,
                        title=f"Knifebot, f = {args.f:g} Hz ({args.fidelity})")
        where = f", current N {current[0]:g} E {current[1]:g} m/s" if any(current) else ""
        plot_paths([res], [label], plot_dir / "path.png", title=f"Path over ground (NED){where}")
        if not args.quiet:
            print(f"  wrote the figures into {plot_dir}")
    return 0


def _print_summary(args, params, res, init, current, steady, water, radius, turning, x_br, alpha,
                   theta_end_deg) -> None:
    fin = res.final
    flowing = any(current)
    print(f"kbctrl.sim ({args.fidelity} fidelity): f = {args.f:g} Hz, V_wave = {args.f * params.wavelength_m:.3f} m/s")
    if any(init):
        print("  initial state: " + ", ".join(f"{n} = {x:g}" for n, x in zip(STATE_NAMES, init)))
    if flowing:
        print(f"  uniform current N {current[0]:g} m/s, E {current[1]:g} m/s (state over ground)")
    if turning:
        print(f"  turn from t = {args.turn_at:g} s: x_br = {x_br * 1000:.1f} mm ({100 * args.xbr_frac:.1f} % L_fin), "
              f"theta_end = {theta_end_deg:.1f} deg, alpha = {math.degrees(alpha):.1f} deg")
    print(f"  at t = {args.t_end:g} s: u = {fin['u']:.4f} m/s, v = {fin['v']:.4f} m/s, "
          f"r = {math.degrees(fin['r']):.2f} deg/s, heading {math.degrees(fin['psi']):.1f} deg, "
          f"position N {fin['x']:.2f} m E {fin['y']:.2f} m")
    if flowing:
        print(f"  through the water at t = {args.t_end:g} s: u = {water['u']:.4f} m/s, v = {water['v']:.4f} m/s, "
              f"position N {water['x']:.2f} m E {water['y']:.2f} m (ground minus c t)")
    print(f"  steady state{' through the water' if flowing else ''}: u = {steady.u:.4f} m/s, v = {steady.v:.4f} m/s, "
          f"r = {math.degrees(steady.r):.2f} deg/s"
          + (f", turning radius {radius:.3f} m ({radius / params.l_hull_m:.2f} L_hull)" if radius else "")
          + ("; over ground that circle drifts with the current" if flowing and radius else ""))
    print(f"  electrical energy {res.energy_j[-1]:.1f} J")


def through_water(final: dict[str, float], current: Sequence[float], t_s: float) -> dict[str, float]:
    """A state over ground at time t as seen through a uniform current: position minus c t, velocity minus c."""
    psi = final["psi"]
    c_n, c_e = current
    u_c = c_n * math.cos(psi) + c_e * math.sin(psi)
    v_c = -c_n * math.sin(psi) + c_e * math.cos(psi)
    return {"x": final["x"] - c_n * t_s, "y": final["y"] - c_e * t_s, "psi": psi,
            "u": final["u"] - u_c, "v": final["v"] - v_c, "r": final["r"]}
