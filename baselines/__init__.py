"""Heuristic user-plane schemes, registered on import (in this order): round_robin, greedy."""

from . import round_robin  # noqa: F401  (first: the reference baseline)
from . import greedy  # noqa: F401,I001
