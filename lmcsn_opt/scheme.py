"""Scheme protocol, Decision, SolveInfo and the registry of user-plane schemes.

A scheme decides, for one snapshot, which links are lit in which slot of a beam-hopping frame:

    class Scheme(Protocol):
        name: str
        def decide(self, snap: Snapshot, state: object | None) -> tuple[Decision, object | None]: ...

State that persists across snapshots goes in and out explicitly. A scheme is one file: a class registered by
name with ``@register(name, OptionsDataclass, ...)``, its options declared with ``lmcsn_opt.options.option``
so a study's ``[scheme_options.NAME]`` table is validated like any other section (unknown keys and bad values
are ConfigErrors), and its capabilities given to ``register``: whether it builds cvxpy programs, whether it
can serve as the fallback of a formulation or as the base pattern of a refining scheme. Every list of scheme
names (the memory estimate's, `lmcsn compare`'s, the fallback and base choices, the listing order) is derived
from this registry. docs/EXTENDING.md walks through writing one.

Where schemes come from (``registry()`` loads them the same way in every process: the main one, the
pipeline's spawned processes and Dask workers):
- the built-ins: every module of the packages lmcsn_opt.baselines and lmcsn_opt.formulations;
- installed packages: the entry-point group ``lmcsn_opt.schemes`` (each entry a module to import);
- a study's ``[schemes] modules`` list (imported when the study is parsed, config.py).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import pkgutil
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Protocol

import numpy as np

from .options import ConfigError

if TYPE_CHECKING:  # pragma: no cover  (annotations only; config imports this module: no Config here)
    from .snapshot import Snapshot

__all__ = ["Decision", "ENTRY_POINT_GROUP", "Scheme", "SchemeEntry", "SolveInfo", "base_schemes", "fallback_schemes",
           "import_scheme_modules", "make", "register", "registry", "scheme_names", "unregister"]

ENTRY_POINT_GROUP = "lmcsn_opt.schemes"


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
        """Slots of the beam-hopping frame."""
        return int(self.alpha.shape[0])


class Scheme(Protocol):
    """A user-plane scheme: for one snapshot, which links are lit in which slot (and optional power and band
    shares). Built by ``make(name, cfg)`` as ``factory(cfg, options)``."""

    name: str

    def decide(self, snap: Snapshot, state: object | None) -> tuple[Decision, object | None]:
        """The decision for ``snap``; ``state`` is what this scheme returned for the previous snapshot of the
        chain (None on the first snapshot of a drop), and the second value is the state for the next one.
        A formulation whose solver fails records the status in Decision.info and returns its fallback's
        pattern; it never raises for a failed solve."""
        ...


@dataclass(frozen=True)
class SchemeEntry:
    """One registered scheme: how to build it and what it can do.

    factory: (cfg, options) -> Scheme (the registered class).
    options: the frozen dataclass of its options (fields declared with lmcsn_opt.options.option).
    doc: one paragraph for docs/CONFIG.md (default: the class docstring).
    uses_cvxpy: it builds cvxpy programs (the memory estimate adds cvxpy's import and a program per cell).
    fallback: a heuristic that cannot fail, usable as a formulation's fallback.
    base: its pattern can be refined by another scheme (power_maxmin, bandwidth_pf).
    compare: it takes part in `lmcsn compare` by default (with a ``solver`` option, or its own
        ``compare_rows``).
    """

    name: str
    factory: Callable
    options: type
    doc: str
    uses_cvxpy: bool = False
    fallback: bool = False
    base: bool = False
    compare: bool = False

    def memory_terms(self, cfg, options: Any, counts: Any) -> list[tuple[str, float, str]]:
        """Extra memory of one step of this scheme beyond the common ones (the dense rows of the lit links, the
        PF scheduler, and a cvxpy program per cell when it uses cvxpy): its factory's static
        ``memory_terms(cfg, options, counts)`` if it has one, as (scale, bytes, label) triples, scale one of
        "cells", "points", "ues", "snapshots" (how the term grows; memcheck.py), ``counts`` memcheck.Counts
        (n_cells, n_points, n_ues, gain_entries, n_margin_links, ...)."""
        fn = getattr(self.factory, "memory_terms", None)
        return list(fn(cfg, options, counts)) if fn is not None else []


_REGISTRY: dict[str, SchemeEntry] = {}
_SEQUENCE: dict[str, int] = {}  # registration order
_LOADED = {"builtin": False}


def register(name: str, options: type, doc: str = "", *, uses_cvxpy: bool = False, fallback: bool = False,
             base: bool = False, compare: bool | None = None):
    """Class decorator: register a user-plane scheme under ``name`` with its options dataclass and its
    capabilities (see SchemeEntry). ``compare`` defaults to: uses cvxpy and has a ``solver`` option."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"scheme name {name!r}: a Python identifier (letters, digits, '_')")

    def deco(cls):
        prev = _REGISTRY[name].factory if name in _REGISTRY else cls
        if (prev.__module__, prev.__qualname__) != (cls.__module__, cls.__qualname__):  # a reload re-registers
            raise ValueError(f"scheme name {name!r} is registered twice: {prev.__module__}.{prev.__qualname__}"
                             f" and {cls.__module__}.{cls.__qualname__}")
        has_solver = "solver" in getattr(options, "__dataclass_fields__", {})
        _REGISTRY[name] = SchemeEntry(name, cls, options, doc or " ".join((cls.__doc__ or "").split()),
                                      uses_cvxpy=uses_cvxpy, fallback=fallback, base=base,
                                      compare=(uses_cvxpy and has_solver) if compare is None else compare)
        _SEQUENCE.setdefault(name, len(_SEQUENCE))
        cls.name = name
        return cls

    return deco


def unregister(name: str) -> None:
    """Remove a registered scheme (a test's toy, a module being reloaded); unknown names are ignored."""
    _REGISTRY.pop(name, None)
    _SEQUENCE.pop(name, None)


def _load_builtin() -> None:
    """Import every module of the built-in scheme packages, then the entry points (once per process). An entry
    point that cannot be loaded is a ConfigError naming it (and the next call tries again)."""
    if _LOADED["builtin"]:
        return
    _LOADED["builtin"] = True  # set first: a module importing the registry while it loads sees what is there
    try:
        for package in ("lmcsn_opt.baselines", "lmcsn_opt.formulations"):
            pkg = importlib.import_module(package)
            for mod in sorted(m.name for m in pkgutil.iter_modules(pkg.__path__)):
                importlib.import_module(f"{package}.{mod}")
        for ep in sorted(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            try:
                ep.load()
            except Exception as exc:  # noqa: BLE001  (a broken plugin is named, not a traceback)
                raise ConfigError(f"entry point {ENTRY_POINT_GROUP}", f"{ep.name} = {ep.value}",
                                  f"an importable module registering schemes ({type(exc).__name__}: {exc})") from None
    except BaseException:
        _LOADED["builtin"] = False
        raise


def import_scheme_modules(modules, key: str = "schemes.modules") -> None:
    """Import the modules a study names (their schemes register on import); a module that cannot be imported
    is a ConfigError naming it."""
    for m in modules:
        try:
            importlib.import_module(m)
        except Exception as exc:  # noqa: BLE001  (any import failure is the study's error)
            raise ConfigError(key, m, f"an importable module registering schemes ({type(exc).__name__}: {exc})") \
                from None


def _listing_key(entry: SchemeEntry) -> tuple:
    """Built-ins before extensions; within each, heuristics before cvxpy schemes; built-ins then by module name
    (whatever the import order was), extensions by registration."""
    module = entry.factory.__module__
    builtin = module.startswith(("lmcsn_opt.baselines.", "lmcsn_opt.formulations."))
    return (not builtin, entry.uses_cvxpy, module if builtin else "", _SEQUENCE[entry.name])


def registry() -> dict[str, SchemeEntry]:
    """All registered schemes (built-ins and entry points loaded on first use), in a fixed listing order:
    the built-ins, heuristics first, then the schemes that build cvxpy programs; then the others likewise."""
    _load_builtin()
    return {e.name: e for e in sorted(_REGISTRY.values(), key=_listing_key)}


def scheme_names() -> tuple[str, ...]:
    """Names of all registered schemes, in the registry's order."""
    return tuple(registry())


def fallback_schemes() -> tuple[str, ...]:
    """Schemes a formulation may fall back to (registered with fallback=True)."""
    return tuple(n for n, e in registry().items() if e.fallback)


def base_schemes() -> tuple[str, ...]:
    """Schemes whose pattern a refining scheme may take as its base (registered with base=True)."""
    return tuple(n for n, e in registry().items() if e.base)


def make(name: str, cfg) -> Scheme:
    """Instantiate a registered scheme with the study's options for it (its defaults if the study sets none)."""
    reg = registry()
    if name not in reg:
        raise ConfigError("schemes.user_plane", name, "one of " + ", ".join(reg))
    entry = reg[name]
    opts = cfg.scheme_options.get(name) or entry.options()
    return entry.factory(cfg, opts)
