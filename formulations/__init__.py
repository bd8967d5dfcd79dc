"""Convex and relaxed scheduling programs (cvxpy), each one a registered Scheme."""

from . import illumination  # noqa: F401  (illumination_lp, illumination_lp_maxmin, illumination_lp_pf)
from . import milp  # noqa: F401,E402  (illumination_milp)
from . import sca  # noqa: F401,E402  (illumination_sca_pf)
from . import wrappers  # noqa: F401,E402  (power_maxmin, bandwidth_pf)
