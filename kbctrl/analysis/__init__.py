"""kbctrl.analysis."""
