"""Example schemes for lmcsn_opt, one file each (docs/EXTENDING.md): delay_fair (a cvxpy formulation) and
busy_cells (a heuristic). Each registers itself when its module is imported."""
