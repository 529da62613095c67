"""``python -m kbctrl.sim``."""
from kbctrl.errors import run_cli
from kbctrl.sim.cli import main

run_cli(main)
