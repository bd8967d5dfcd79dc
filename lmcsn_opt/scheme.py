"""Scheme protocol, Decision, SolveInfo and the registry of user-plane schemes.

A scheme decides, for one snapshot, which links are lit in which slot of a beam-hopping frame:

    class Scheme(Protocol):
        name: str
        def decide(self, snap: Snapshot, state: object | None) -> tuple[Decision, object | None]: ...

State that persists across snapshots goes in and out explicitly. Schemes register by name with an
options dataclass (declared with config._opt), so a study's ``[scheme_options.NAME]`` table is
validated like any other section: unknown keys and bad values are ConfigErrors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np


@dataclass(frozen=True)
class SolveInfo:
    """How a decision was obtained (heuristics: solver "heuristic", status "ok")."""

    solver: str = "heuristic"
    status: str = "ok"
    objective: float = float("nan")
    bound: float = float("nan")
    compile_s: float = 0.0
    solve_s: float = 0.0
    iterations: int = 0
    rounds: int = 0  # surrogate solves of an iterative method (successive convex approximation); 0 otherwise
    stop: str = ""  # why the iterations stopped (tolerance, max_rounds, solver)
    build_s: float = 0.0  # building the instance from the snapshot (0: not timed apart)
    rounding_s: float = 0.0  # rounding the relaxation to a frame
    polish_s: float = 0.0  # local search on the rounded frame


@dataclass(frozen=True)
class Decision:
    """What a scheme chose for one snapshot."""

    scheme: str
    alpha: np.ndarray  # [slot, link] bool: link lit in slot of the hopping frame
    power_share: np.ndarray | None = None  # [slot, link] multiplier of the beam's nominal power
    bandwidth_share: np.ndarray | None = None  # [slot, link] share of the band used by the beam
    relaxed: np.ndarray | None = None  # [link] fractional solution when there is one
    info: SolveInfo = field(default_factory=SolveInfo)
    in_beam: str = "pf_scheduler"  # how a lit beam's band is shared: PF scheduler, or "bandwidth_pf" shares
    in_beam_solver: str = "clarabel"

    def __post_init__(self):
        if self.alpha.ndim != 2 or self.alpha.dtype != bool:
            raise ValueError(f"Decision.alpha must be a boolean [slot, link] array, got {self.alpha.dtype}"
                             f" {self.alpha.shape}")
        for name in ("power_share", "bandwidth_share"):
            a = getattr(self, name)
            if a is not None and a.shape != self.alpha.shape:
                raise ValueError(f"Decision.{name} has shape {a.shape}, expected {self.alpha.shape}")

    @property
    def n_slots(self) -> int:
        return int(self.alpha.shape[0])


class Scheme(Protocol):
    name: str

    def decide(self, snap, state: object | None) -> tuple[Decision, object | None]: ...


@dataclass(frozen=True)
class _Entry:
    factory: Callable  # (cfg, options) -> Scheme
    options: type  # frozen dataclass of options (config._opt fields)
    doc: str


_REGISTRY: dict[str, _Entry] = {}


def register(name: str, options: type, doc: str = ""):
    """Class decorator: register a user-plane scheme under ``name`` with its options dataclass."""

    def deco(cls):
        _REGISTRY[name] = _Entry(cls, options, doc or " ".join((cls.__doc__ or "").split()))
        cls.name = name
        return cls

    return deco


def _load_builtin():
    from . import baselines  # noqa: F401  (registers round_robin, greedy)
    from . import formulations  # noqa: F401  (registers the cvxpy formulations)


_BUILTIN_ORDER = ("round_robin", "greedy", "illumination_lp", "illumination_lp_maxmin", "illumination_lp_pf",
                  "illumination_sca_pf", "illumination_sca_pf_assoc", "illumination_milp", "power_maxmin", "bandwidth_pf")


def registry() -> dict[str, _Entry]:
    """All registered schemes (built-ins loaded on first use), built-ins first in a fixed order, then
    others in registration order, whatever the import order was."""
    _load_builtin()
    names = [n for n in _BUILTIN_ORDER if n in _REGISTRY] + [n for n in _REGISTRY if n not in _BUILTIN_ORDER]
    return {n: _REGISTRY[n] for n in names}


def scheme_names() -> tuple[str, ...]:
    return tuple(registry())


def make(name: str, cfg) -> Scheme:
    """Instantiate a registered scheme with the study's options for it."""
    from .config import ConfigError

    reg = registry()
    if name not in reg:
        raise ConfigError("schemes.user_plane", name, "one of " + ", ".join(reg))
    entry = reg[name]
    opts = cfg.scheme_options.get(name) or entry.options()
    return entry.factory(cfg, opts)
