"""The ``kbctrl`` command: one entry point with a subcommand per tool.

``kbctrl NAME ARGS`` runs exactly ``python -m kbctrl.NAME ARGS``: the same parser,
the same outputs, the same exit status (2 for a user's mistake, with one line).
"""
from __future__ import annotations

import importlib
import sys

from kbctrl.errors import run_cli

COMMANDS: dict[str, str] = {
    "mpc": "the NMPC on a waypoint course (the main job)",
    "sim": "straight swimming, then a turn, on either fidelity",
    "breakpoint": "the breaking point that maximises yaw authority",
    "analysis": "trim, linearisation, LQR/PID design and closed-loop analyses",
    "campaign": "Monte Carlo and sweep campaigns, local or on a Dask cluster",
    "identify": "fit the model's coefficients to logged runs, with intervals; design the experiment",
    "link": "the MPC steering a robot over its radio link (UDP or serial), with failsafe",
    "robot": "the simulated robot behind the link's line protocol, in scaled wall-clock time",
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: kbctrl COMMAND [OPTIONS]   (kbctrl COMMAND --help for a command's options)", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Dispatch ``kbctrl COMMAND ARGS`` to ``kbctrl.COMMAND``'s ``main``."""
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        sys.exit(0 if args else 2)
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"error: kbctrl: unknown command '{name}' (expected one of: {', '.join(COMMANDS)})",
              file=sys.stderr)
        sys.exit(2)
    module = importlib.import_module(f"kbctrl.{name}.cli")
    sys.argv[0] = f"kbctrl {name}"
    run_cli(module.main, rest)


if __name__ == "__main__":
    main()
