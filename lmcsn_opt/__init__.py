"""lmcsn_opt: a research toolkit for LEO mega-constellation satellite networks."""

__version__ = "0.1.0"
