"""``python -m kbctrl.identify``."""
from kbctrl.errors import run_cli
from kbctrl.identify.cli import main

run_cli(main)
