"""kbctrl.plots."""
