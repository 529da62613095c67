"""The ``python -m kbctrl.breakpoint`` command (also ``kbctrl breakpoint``).

Parse, call kbctrl.breakpoint.optimise, print, write.
"""
from __future__ import annotations

import math

from kbctrl.breakpoint.optimise import OBJECTIVES, BreakpointResult, check_request, optimise_breakpoint
from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.params import VesselParams, load_params
from kbctrl.options import add_config, add_fidelity, add_outputs, check_writable, plot_folder


def describe(res: BreakpointResult, params: VesselParams) -> str:
    """A one-paragraph answer for a person: the optimum, the best ray and how it was found."""
    theta_deg = math.degrees(res.theta_end_rad)
    what = {"yaw-moment": "the largest yaw moment", "turn-radius": "the tightest steady turn",
            "yaw-rate": "the largest steady yaw rate"}[res.objective]
    flow = {"hover": "hovering (u = v = 0)",
            "cruise": f"at the cruise speed u = {res.u_m_s:.4f} m/s (v = 0)",
            "surge": f"at u = {res.u_m_s:.4g} m/s, v = {res.v_m_s:.4g} m/s",
            "steady-turn": "in the steady turn"}[res.flow]

    def fmt(value: float) -> str:
        if res.objective == "yaw-moment":
            return f"M_yaw = {value * 1e3:.4f} mN m"
        if res.objective == "turn-radius":
            return f"radius = {value:.4f} m ({value / params.l_hull_m:.2f} L_hull)"
        return f"r = {math.degrees(value):.3f} deg/s"

    loss = abs(res.best_ray_value - res.value) / abs(res.value) * 100 if res.value else 0.0
    text = (f"For {what} at theta_end,mean = {theta_deg:g} deg and f = {res.f_hz:g} Hz, {flow}, break the fin at "
            f"x_br = {res.x_br_m * 1e3:.2f} mm ({100 * res.xbr_frac:.2f} % of L_fin; alpha = "
            f"{math.degrees(res.alpha_rad):.1f} deg): {fmt(res.value)}.")
    if res.flow == "steady-turn":
        text += (f" The steady turn there has u = {res.u_m_s:.4f} m/s, v = {res.v_m_s:.4f} m/s, "
                 f"r = {math.degrees(res.r_rad_s):.3f} deg/s.")
    text += (f" The robot breaks at rays only: the best is ray {res.best_ray_index} "
             f"(x_br = {res.best_ray_m * 1e3:.1f} mm, {100 * res.best_ray_frac:.1f} % of L_fin), "
             f"{fmt(res.best_ray_value)}, {loss:.1f} % "
             f"{'larger' if res.objective == 'turn-radius' else 'less'} than the continuous optimum.")
    if res.theta_end_rad > params.theta_end_max_rad + 1e-12:
        text += (f" Note: theta_end,mean is beyond the actuator limit theta_end_max = "
                 f"{math.degrees(params.theta_end_max_rad):g} deg.")
    text += (f" Global over (0, L_fin]: grid of {len(res.grid_x_br_m)} points, then IPOPT within the best grid "
             f"bracket ({res.solver_status}).")
    return text


def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m kbctrl.breakpoint",
                description="The breaking point x_br that maximises yaw authority for a fin deflection.")
    ap.add_argument("--theta-end", type=float, required=True, metavar="DEG",
                    help="mean deflection of the last ray theta_end,mean in deg, in (0, 90)")
    ap.add_argument("--f", type=float, default=2.0, metavar="HZ", help="wave frequency in Hz; default 2")
    ap.add_argument("--objective", choices=OBJECTIVES, default="yaw-moment",
                    help="what to optimise; default yaw-moment")
    flow = ap.add_mutually_exclusive_group()
    flow.add_argument("--surge", type=float, metavar="U", help="surge speed u in m/s for the yaw moment (v = 0)")
    flow.add_argument("--cruise", action="store_true",
                      help="take the yaw moment at the steady straight-swimming speed at f")
    add_config(ap)
    add_fidelity(ap)
    add_outputs(ap)
    args = ap.parse_args(argv)
    plot_dir = plot_folder(args, "breakpoint")
    check_writable(args.out, "--out", folder=True)
    check_writable(plot_dir, "--plot", folder=True)
    check_writable(args.json, "--json")

    params = load_params(args.config)
    if args.surge is not None:
        if not math.isfinite(args.surge):
            raise UserError(f"--surge must be a finite number, got {args.surge}")
        flow_state: str | tuple[float, float] = (args.surge, 0.0)
    else:
        flow_state = "cruise" if args.cruise else "hover"
    if args.objective != "yaw-moment" and flow_state != "hover":
        raise UserError(f"--surge and --cruise apply to the yaw-moment objective only; {args.objective} "
                        f"uses the steady (u, v, r) balance")
    theta = math.radians(args.theta_end) if math.isfinite(args.theta_end) else args.theta_end
    check_request(params, theta, args.f, args.objective, flow_state)

    res = optimise_breakpoint(params, theta, args.f, args.objective, flow_state, fidelity=args.fidelity)
    record = {**res.as_dict(), "config": str(args.config), "fidelity": args.fidelity}
    if not args.quiet:
        print(f"kbctrl.breakpoint ({args.fidelity} fidelity): {describe(res, params)}")
    if args.objective == "turn-radius":
        rate = optimise_breakpoint(params, theta, args.f, "yaw-rate", fidelity=args.fidelity)
        if not args.quiet:
            print(f"Separately, the largest steady yaw rate: {describe(rate, params)}")
        record["yaw_rate_opt"] = {k: rate.as_dict()[k] for k in
                                  ("xbr_opt_m", "xbr_opt_frac", "value", "unit", "best_ray_frac", "best_ray_value")}
    if args.out:
        write_json(args.out / "breakpoint.json", record)
    if args.json:
        write_json(args.json, record)
    if plot_dir is not None:
        from kbctrl.plots.breakpoint import plot_breakpoint
        plot_breakpoint(res, plot_dir / "breakpoint.png")
        if not args.quiet:
            print(f"  wrote {plot_dir / 'breakpoint.png'}")
    return 0
