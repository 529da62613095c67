"""``python -m kbctrl`` is the ``kbctrl`` command."""
from kbctrl.cli import main

main()
