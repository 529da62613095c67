"""``python -m kbctrl.mpc``."""
from kbctrl.errors import run_cli
from kbctrl.mpc.cli import main

run_cli(main)
