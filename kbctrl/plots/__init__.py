"""Figures drawn from result objects (matplotlib). Compute modules never import this package.

Importing it changes no matplotlib setting and selects no backend: figures are
``matplotlib.figure.Figure`` objects drawn in kbctrl's style context and saved directly.
"""
