"""kbctrl.model."""
