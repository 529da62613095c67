"""kbctrl.sim."""
