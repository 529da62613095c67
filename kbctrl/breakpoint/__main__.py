"""``python -m kbctrl.breakpoint``."""
from kbctrl.breakpoint.cli import main
from kbctrl.errors import run_cli

run_cli(main)
