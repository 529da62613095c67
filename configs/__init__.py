"""The shipped configurations, installed as package data of kbctrl (``kbctrl.configs``).

The vessel (knifebot.yaml), the controllers (lqr.yaml, pid.yaml, mpc.yaml), the courses
(paths/) and the campaign specs (campaigns/). :mod:`kbctrl.resources` finds them from any
folder, in a checkout or an installed wheel.
"""
