"""The ``python -m kbctrl.analysis`` command (also ``kbctrl analysis``).

Parse, call kbctrl.analysis.loops, print, write.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from kbctrl.analysis.loops import (
    CONTROLLERS,
    DEFAULT_F0_HZ,
    DEFAULT_XBR_FRAC,
    Analysis,
    _flat_gains,
    analyse,
    closed_loop_poles_exact,
    setup_lqr,
    setup_pid,
)
from kbctrl.design import lqr as lqr_mod
from kbctrl.design import pid as pid_mod
from kbctrl.design.linearize import check_operating_point
from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.config import read_yaml
from kbctrl.model.params import VesselParams, load_params
from kbctrl.options import add_config, add_fidelity, add_outputs, check_writable, plot_folder


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = ArgumentParser(prog="python -m kbctrl.analysis", description=__doc__.splitlines()[0])
    ap.add_argument("--controller", required=True, choices=CONTROLLERS, help="the design to analyse")
    add_fidelity(ap, "model fidelity of the trim, the design and the nonlinear steps; default paper")
    ap.add_argument("--f", type=float, default=DEFAULT_F0_HZ, help="trim wave frequency f0 in Hz; default 2")
    ap.add_argument("--xbr-frac", type=float, default=DEFAULT_XBR_FRAC,
                    help="trim breaking point x_br0 as a fraction of L_fin; default 0.133")
    add_config(ap, "--vessel")
    ap.add_argument("--controller-config", type=Path, metavar="PATH",
                    help="controller config (default: the shipped lqr.yaml or pid.yaml)")
    ap.add_argument("--heading-step", type=float, default=30.0, help="heading step in deg; default 30")
    ap.add_argument("--surge-step", type=float, default=0.05, help="surge-speed step in m/s; default 0.05")
    ap.add_argument("--t-heading", type=float, help="heading-step run length in s; default 100 x max(1, 2 Hz / f0)")
    ap.add_argument("--t-surge", type=float, help="surge-step run length in s; default 30 x max(1, 2 Hz / f0)")
    ap.add_argument("--scheduled", action="store_true",
                    help="run the steps with the whole gain schedule (LQR and PID)")
    ap.add_argument("--no-anti-windup", action="store_true", help="switch the integrators' anti-windup off")
    add_outputs(ap, plot_dir_alias=True)
    ap.add_argument("--write-gains", type=Path, metavar="PATH", help="PID: write the tuned gains as a YAML config")
    return ap.parse_args(argv)


def _load_vessel(path: Path) -> VesselParams:
    """The vessel config; a controller config passed as --config (its old meaning) is named as such."""
    try:
        return load_params(path)
    except UserError:
        try:
            data = read_yaml(path)
        except UserError:
            data = {}
        if {"q", "r"} <= set(data) or "loops" in data or "heading" in data or "schedule_f0_hz" in data:
            raise UserError(f"--config {path}: this is a controller config; --config is the vessel file, "
                            f"pass a controller config as --controller-config") from None
        raise


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    plot_dir = plot_folder(args, "analysis")
    for path, option, folder in ((args.out, "--out", True), (plot_dir, "--plot", True), (args.json, "--json", False),
                                 (args.write_gains, "--write-gains", False)):
        check_writable(path, option, folder)
    for name in ("f", "xbr_frac", "heading_step", "surge_step"):
        if not math.isfinite(getattr(args, name)):
            raise UserError(f"--{name.replace('_', '-')} must be a finite number, got {getattr(args, name)}")
    if not 0 < abs(args.heading_step) < 180:
        raise UserError(f"--heading-step must satisfy 0 < |step| < 180 deg, got {args.heading_step:g}")
    # Heading authority falls ~ f0^2 and the loops slow down with it: longer runs at low f0.
    stretch = max(1.0, DEFAULT_F0_HZ / args.f) if args.f > 0 else 1.0
    t_heading = 100.0 * stretch if args.t_heading is None else args.t_heading
    t_surge = 30.0 * stretch if args.t_surge is None else args.t_surge
    for name, value in (("--t-heading", t_heading), ("--t-surge", t_surge)):
        if not (math.isfinite(value) and 1.0 <= value <= 3600.0):
            raise UserError(f"{name} must lie in [1, 3600] s, got {value:g}")
    if args.surge_step == 0:
        raise UserError("--surge-step must be non-zero")
    if args.write_gains is not None and args.controller != "pid":
        raise UserError("--write-gains applies to --controller pid only")
    params = _load_vessel(args.config)
    x_br0 = args.xbr_frac * params.l_fin_m
    check_operating_point(params, args.f, x_br0)
    cfg: lqr_mod.LQRConfig | pid_mod.PIDConfig
    if args.controller == "lqr":
        cfg_path = args.controller_config or lqr_mod.DEFAULT_LQR_CONFIG
        cfg = lqr_mod.load_lqr_config(cfg_path, args.fidelity)
        setup = setup_lqr(params, cfg, args.f, x_br0, scheduled=args.scheduled)
    else:
        cfg_path = args.controller_config or pid_mod.DEFAULT_PID_CONFIG
        cfg = pid_mod.load_pid_config(cfg_path, args.fidelity)
        tuned_on = (cfg.tuned_at or {}).get("fidelity", args.fidelity)
        if tuned_on != args.fidelity:
            raise UserError(f"{cfg_path}: its gains were tuned on the {tuned_on} fidelity, not {args.fidelity}: "
                            f"use --fidelity {tuned_on} or retune")
        if args.scheduled and cfg.gains is not None:
            raise UserError(f"--scheduled: {cfg_path} holds fixed gains, which cannot be retuned over the schedule")
        setup = setup_pid(params, cfg, args.f, x_br0, scheduled=args.scheduled)
    trim_u = setup.lin.trim.u0_m_s
    if trim_u + args.surge_step <= 0:
        raise UserError(f"--surge-step {args.surge_step:g} m/s would ask for u <= 0 from u0 = {trim_u:.3f} m/s")
    result = analyse(params, setup, math.radians(args.heading_step), args.surge_step, t_heading, t_surge,
                     anti_windup=not args.no_anti_windup, envelope_cfg=cfg)
    result.meta = {"config": str(cfg_path), "controller_config": str(cfg_path), "vessel": str(args.config),
                   "fidelity": args.fidelity, "f0_hz": args.f,
                   "x_br0_m": x_br0, "xbr_frac": args.xbr_frac, "anti_windup": not args.no_anti_windup}
    if not args.quiet:
        _print_summary(result, params)
    if args.out:
        write_json(args.out / "analysis.json", result.to_dict())
    if args.json:
        write_json(args.json, result.to_dict())
    if args.write_gains:
        assert isinstance(cfg, pid_mod.PIDConfig)  # --write-gains with LQR was refused above
        tuned = {"f0_hz": args.f, "x_br0_m": x_br0, "fidelity": args.fidelity}
        pid_mod.write_gains_yaml(args.write_gains, cfg, pid_mod.PIDGains(**_flat_gains(setup.design["gains"])), tuned)
    if plot_dir is not None:
        from kbctrl.plots.analysis import plot_analysis
        plot_analysis(result, plot_dir)
        if not args.quiet:
            print(f"  wrote the figures into {plot_dir}")
    return 0


def fmt(x, spec=".2f", unit="") -> str:
    """A number for the summary, or "-" for None, inf and NaN."""
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:{spec}}{unit}"


def _poles_text(poles) -> str:
    def part(x):
        return "0" if abs(x) < 5e-5 else f"{x:+.4f}"
    return ", ".join(part(z.real) + (f"{z.imag:+.4f}j" if abs(z.imag) >= 5e-5 else "") for z in poles)


def _print_summary(res: Analysis, params: VesselParams) -> None:
    lin, s = res.setup.lin, res.setup
    d = lin.damping
    print(f"kbctrl.analysis ({s.kind}, {lin.fidelity} fidelity): trim f0 = {lin.trim.f0_hz:g} Hz, "
          f"x_br0 = {lin.trim.x_br0_m * 1000:.1f} mm ({100 * lin.trim.x_br0_m / params.l_fin_m:.1f} % L_fin), "
          f"u0 = {lin.trim.u0_m_s:.4f} m/s")
    print(f"  open-loop poles (exact A): {_poles_text(lin.open_loop_poles)} 1/s")
    if d.method == "none":
        print(f"  damping: none ({d.note})")
    else:
        print(f"  damping: describing function at {d.amplitude_frac:g} x full turn (v_amp {d.v_amp_m_s:.4f} m/s, "
              f"r_amp {math.degrees(d.r_amp_rad_s):.2f} deg/s): d_v = {d.sway_1_s:.4f} 1/s, d_r = {d.yaw_1_s:.4f} 1/s")
    for name, loop in res.loops.items():
        m = loop.margins
        print(f"  {name:7s} loop (at {loop.channel}): GM {fmt(m['gm_db'], '.1f', ' dB')}, "
              f"PM {fmt(m['pm_deg'], '.1f', ' deg')}, crossover {fmt(m['wc_rad_s'], '.3f', ' rad/s')}")
    for name, st in res.steps.items():
        scale, unit = (180 / math.pi, "deg") if name == "heading" else (1.0, "m/s")
        nl, li = st.nonlinear, st.linear
        print(f"  {name:7s} step {st.amplitude * scale:g} {unit}: nonlinear rise {fmt(nl['rise_s'], '.1f', ' s')}, "
              f"overshoot {fmt(nl['overshoot_pct'], '.1f', ' %')}, settling {fmt(nl['settling_s'], '.1f', ' s')}"
              f" | linear {fmt(li['rise_s'], '.1f', ' s')}, {fmt(li['overshoot_pct'], '.1f', ' %')}, "
              f"{fmt(li['settling_s'], '.1f', ' s')}")
    exact = closed_loop_poles_exact(lin, s.law)
    print(f"  slowest closed-loop pole: {max(res.poles.real):.4f} 1/s (design model), "
          f"{max(exact.real):.4f} 1/s (exact A)")
    if res.envelope:
        env = res.envelope
        worst = min(env, key=lambda r: r["heading"]["pm_deg"])
        what = "retuned at each f0" if env[0]["retuned"] else "fixed gains"
        print(f"  envelope ({len(env)} trims, {what}): smallest heading PM {worst['heading']['pm_deg']:.1f} deg "
              f"at f0 = {worst['f0_hz']:g} Hz; largest real pole "
              f"{max(max(r['max_real_pole'], r['max_real_pole_exact']) for r in env):.4f} 1/s")
        held = min(env, key=lambda r: r["held"]["heading"]["pm_deg"])
        print(f"  held at f0 = {lin.trim.f0_hz:g} Hz over the envelope: smallest heading PM "
              f"{held['held']['heading']['pm_deg']:.1f} deg at f0 = {held['f0_hz']:g} Hz; largest real pole "
              f"{max(max(r['held']['max_real_pole'], r['held']['max_real_pole_exact']) for r in env):.4f} 1/s")
