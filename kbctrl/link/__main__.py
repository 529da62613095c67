"""``python -m kbctrl.link``."""
from kbctrl.errors import run_cli
from kbctrl.link.cli import main

run_cli(main)
