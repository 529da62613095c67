"""kbctrl.mpc."""
