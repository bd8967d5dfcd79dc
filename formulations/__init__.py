"""Convex and relaxed scheduling programs (cvxpy), each one a registered Scheme.

Every module here is imported by the registry (lmcsn_opt.scheme.registry), so a new formulation is one file
with an ``@register`` class: nothing to add to this package."""
