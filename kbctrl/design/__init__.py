"""kbctrl.design."""
