"""kbctrl.campaign."""
