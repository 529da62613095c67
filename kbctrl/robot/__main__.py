"""``python -m kbctrl.robot``."""
from kbctrl.errors import run_cli
from kbctrl.robot.cli import main

run_cli(main)
