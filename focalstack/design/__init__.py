"""Camera design: the angular and Monte Carlo sampling a scene needs, and the checks of a design that cannot work."""
