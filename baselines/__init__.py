"""Heuristic user-plane schemes (round_robin, greedy) and the beam-hopping frame they share (hopping.py).

Every module here is imported by the registry (lmcsn_opt.scheme.registry), so a new heuristic is one file
with an ``@register`` class: nothing to add to this package."""
