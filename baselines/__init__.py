"""Heuristic schemes (round robin, PF, greedy, Nearest, SSB-plan-nearest). Populated by the user-plane issue."""
