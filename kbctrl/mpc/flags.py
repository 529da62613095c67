"""The command-line flags that override MPC settings, shared by ``kbctrl.mpc`` and ``kbctrl.link``."""
from __future__ import annotations

import math

import yaml

from kbctrl.errors import UserError
from kbctrl.mpc.nmpc import FEEDBACKS, GUIDANCES
from kbctrl.mpc.progress import RULES
from kbctrl.mpc.qp import QP_SOLVERS


def add_setting_flags(ap) -> None:
    """``--guidance``, ``--waypoint-rule``, ``--qp``, ``--rti-feedback``, ``--budget-ms``, ``--f-step`` and
    ``--set KEY=VALUE``."""
    ap.add_argument("--guidance", choices=GUIDANCES,
                    help="los: line of sight on the legs between waypoints; plan: track a planned Dubins / "
                         "Reeds-Shepp path (default: the MPC config's, plan)")
    ap.add_argument("--waypoint-rule", choices=RULES,
                    help="circle: a waypoint counts inside its acceptance circle; gate: on crossing its gate "
                         "(default: the MPC config's, circle)")
    ap.add_argument("--qp", choices=QP_SOLVERS,
                    help="the real-time iteration's QP solver (default: the MPC config's qp_solver, hpipm)")
    ap.add_argument("--rti-feedback", choices=FEEDBACKS,
                    help="qp: the feedback solves the prepared QP; sensitivity: the preparation solves it at the "
                         "predicted state and the feedback moves its solution to the measured one along its KKT system "
                         "(hpipm only); auto: sensitivity where it can run, else qp (default: the MPC config's "
                         "rti_feedback, auto)")
    ap.add_argument("--budget-ms", type=float, metavar="MS",
                    help="hard time budget of the feedback phase in ms: on an overrun the shifted plan's input is "
                         "applied and counted (default: the MPC config's budget_ms, 0 = none)")
    ap.add_argument("--f-step", type=float, metavar="HZ",
                    help="quantise f to steps of HZ, as the robot's firmware does (0.5); the MPC relaxes and rounds "
                         "(default: the MPC config's f_step_hz, 0 = continuous)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set_settings",
                    help="replace one of the MPC config's settings (repeatable; VALUE read as YAML, checked as "
                         "the file is), e.g. --set plan_speed_m_s=0.16")


def parse_set(items) -> dict:
    """``KEY=VALUE`` strings as settings, each VALUE read as YAML (``0.16``, ``true``, ``auto``)."""
    out: dict = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. plan_speed_m_s=0.16")
        if key in out:
            raise UserError(f"--set {key}: given twice")
        try:
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise UserError(f"--set {item!r}: the value is not valid YAML") from None
    return out


def setting_flags(args) -> dict:
    """The MPC settings the command line overrides, each flag checked for what it can be."""
    given = parse_set(getattr(args, "set_settings", None) or [])
    out: dict = {}
    if args.guidance:
        out["guidance"] = args.guidance
    if args.waypoint_rule:
        out["waypoint_rule"] = args.waypoint_rule
    if args.qp:
        out["qp_solver"] = args.qp
    if args.rti_feedback:
        out["rti_feedback"] = args.rti_feedback
    for flag, key in (("budget_ms", "budget_ms"), ("f_step", "f_step_hz")):
        value = getattr(args, flag)
        if value is None:
            continue
        if not (math.isfinite(value) and value >= 0):
            raise UserError(f"--{flag.replace('_', '-')} must be a number >= 0, got {value:g}")
        out[key] = value
    for key, value in out.items():
        if key in given and given[key] != value:
            raise UserError(f"--set {key}={given[key]!r} contradicts the flag that sets {key} to {value!r}")
    return {**given, **out}
