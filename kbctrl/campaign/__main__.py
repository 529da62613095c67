"""``python -m kbctrl.campaign``."""
from kbctrl.campaign.cli import main
from kbctrl.errors import run_cli

run_cli(main)
