"""kbctrl.breakpoint."""
