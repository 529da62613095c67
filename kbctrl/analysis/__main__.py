"""``python -m kbctrl.analysis``."""
from kbctrl.analysis.cli import main
from kbctrl.errors import run_cli

run_cli(main)
