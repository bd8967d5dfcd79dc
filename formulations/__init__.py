"""Convex and relaxed scheduling programs (cvxpy); each one a Scheme. Populated by the formulations issue."""
