"""``python -m kbctrl`` is the ``kbctrl`` command."""
from .cli import main

main()
