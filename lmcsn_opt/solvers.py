"""Solver plumbing shared by every cvxpy program (formulations, the in-beam band shares): which solvers are
installed, one ``solve`` that records status, times and iterations and never raises for solver trouble, and
the solvers' own output kept off stdout.

Every solve records solver, status, objective, compile_s, solve_s (the solver's own time, and the wall clock
around the call) and iterations; a solver that is not installed, raises, times out or ends in any status but
"optimal" is recorded with that status, and the caller falls back to a named baseline (docs/MODEL.md,
"Solver facts the formulations rest on").

Solver output (HiGHS's licence banner, Clarabel/OSQP/SCS iteration logs) never reaches stdout unless
verbose: ``solve`` runs the solver inside ``solver_output``, which points file descriptor 1 at /dev/null
(the banner comes from C/C++/Rust code, below sys.stdout) and restores it after. Verbose is the ``verbose``
argument or the environment variable LMCSN_SOLVER_VERBOSE=1, which ``lmcsn run --verbose`` and ``lmcsn
compare --verbose`` set (``verbose_solvers``) so that every solve below them and in their worker
processes sees it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["CVXPY_NAME", "SOLVERS", "SolveOutcome", "installed_solvers", "solve", "solver_output",
           "solvers_verbose", "verbose_solvers"]

SOLVERS = ("clarabel", "osqp", "highs", "scs")
CVXPY_NAME = {"clarabel": "CLARABEL", "osqp": "OSQP", "highs": "HIGHS", "scs": "SCS"}


def installed_solvers() -> tuple[str, ...]:
    """The SOLVERS cvxpy can drive here."""
    import cvxpy as cp

    have = set(cp.installed_solvers())
    return tuple(s for s in SOLVERS if CVXPY_NAME[s] in have)


VERBOSE_ENV = "LMCSN_SOLVER_VERBOSE"
_FD_LOCK = threading.Lock()
_FD_STATE = {"depth": 0, "saved": None}


def solvers_verbose() -> bool:
    """Whether solver output is to be shown: LMCSN_SOLVER_VERBOSE=1 (``lmcsn run/compare --verbose``)."""
    return os.environ.get(VERBOSE_ENV, "") == "1"


@contextlib.contextmanager
def verbose_solvers(verbose: bool):
    """Within the block, every ``solve`` (also in worker processes started within it, which inherit the
    environment) shows its solver's output if ``verbose``, else hides it; the previous setting is
    restored after."""
    old = os.environ.get(VERBOSE_ENV)
    os.environ[VERBOSE_ENV] = "1" if verbose else "0"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(VERBOSE_ENV, None)
        else:
            os.environ[VERBOSE_ENV] = old


def _flush_c_stdio() -> None:
    """Flush C stdio buffers (a solver's printf to a pipe or file is block-buffered: unflushed, it would
    reach the real stdout after fd 1 is restored)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no libc symbol table (not Linux/macOS): nothing to flush
        pass


@contextlib.contextmanager
def solver_output(verbose: bool = False):
    """Hide whatever is written to stdout within the block, at the file-descriptor level (C and Rust
    solver code writes to fd 1 directly, below sys.stdout), unless ``verbose``: fd 1 points at /dev/null
    and is restored after, with Python's and C's stdout buffers flushed on both sides so that nothing
    written before or after moves across. stderr is left alone (warnings and errors stay visible).

    Thread safety: fd 1 belongs to the whole process. Nested and concurrent blocks share one redirection
    (a counter under a lock: the first to enter redirects, the last to leave restores), so a block never
    restores fd 1 while another thread's solve is still running; but while any thread is inside a block,
    every thread's stdout is hidden. The project solves in one thread per process (workers are
    processes), where this does not arise."""
    if verbose:
        yield
        return
    with _FD_LOCK:
        if _FD_STATE["depth"] == 0:
            try:
                sys.stdout.flush()
            except (AttributeError, ValueError, OSError):
                pass
            _flush_c_stdio()
            try:
                saved = os.dup(1)
            except OSError:  # no fd 1 (closed stdout): nothing can reach stdout anyway
                saved = None
            if saved is not None:
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, 1)
                os.close(null)
            _FD_STATE["saved"] = saved
        _FD_STATE["depth"] += 1
    try:
        yield
    finally:
        with _FD_LOCK:
            _FD_STATE["depth"] -= 1
            if _FD_STATE["depth"] == 0:
                try:
                    sys.stdout.flush()  # Python-level writes of the block go where they would have gone: nowhere
                except (AttributeError, ValueError, OSError):
                    pass
                _flush_c_stdio()
                saved, _FD_STATE["saved"] = _FD_STATE["saved"], None
                if saved is not None:
                    os.dup2(saved, 1)
                    os.close(saved)


@dataclass
class SolveOutcome:
    """What one solve gave: status ("optimal" or why not), the objective and the times."""

    status: str
    value: np.ndarray | None
    objective: float
    compile_s: float
    solve_s: float
    wall_s: float
    iterations: int


def solve(problem, solver: str, time_limit_s: float, warm_start: bool = False, verbose: bool = False,
          max_iters: int | None = None, settings: dict | None = None) -> SolveOutcome:
    """Solve a cvxpy problem with one of SOLVERS; never raises for solver trouble. ``settings``: extra
    solver options (solver names as keys, e.g. {"clarabel": {"tol_gap_rel": 1e-7}}). The solver's output
    reaches stdout only if ``verbose`` or LMCSN_SOLVER_VERBOSE=1 (``solver_output``)."""
    import cvxpy as cp

    verbose = bool(verbose) or solvers_verbose()

    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; allowed: {', '.join(SOLVERS)}")
    if solver not in installed_solvers():
        return SolveOutcome("not_installed", None, float("nan"), 0.0, 0.0, 0.0, 0)
    opts: dict = {}
    if solver == "clarabel":
        opts["time_limit"] = time_limit_s
        if max_iters:
            opts["max_iter"] = max_iters
    elif solver == "highs":
        opts["time_limit"] = time_limit_s
        opts["log_to_console"] = verbose  # highspy prints its banner otherwise (solver_output hides it too)
        opts["output_flag"] = verbose
    elif solver == "osqp":
        opts["time_limit"] = time_limit_s
        opts["max_iter"] = max_iters or 20000
    elif solver == "scs":
        opts["time_limit_secs"] = time_limit_s
        if max_iters:
            opts["max_iters"] = max_iters
    opts.update((settings or {}).get(solver, {}))
    t0 = time.perf_counter()
    try:
        with solver_output(verbose):
            problem.solve(solver=getattr(cp, CVXPY_NAME[solver]), warm_start=warm_start, verbose=verbose, **opts)
    except cp.error.SolverError as exc:
        wall = time.perf_counter() - t0
        return SolveOutcome(f"solver_error: {str(exc).splitlines()[0][:80]}", None, float("nan"), 0.0, wall, wall, 0)
    except (cp.error.DCPError, cp.error.DGPError) as exc:  # a formulation the solver cannot take
        return SolveOutcome(f"not_applicable: {exc.__class__.__name__}", None, float("nan"), 0.0, 0.0, 0.0, 0)
    wall = time.perf_counter() - t0
    st = problem.solver_stats
    compile_s = float(getattr(problem, "compilation_time", None) or 0.0)
    solve_s = float(st.solve_time) if st is not None and st.solve_time is not None else max(wall - compile_s, 0.0)
    iters = int(st.num_iters) if st is not None and st.num_iters is not None else 0
    status = str(problem.status)
    return SolveOutcome(status, None, float(problem.value) if problem.value is not None else float("nan"),
                        compile_s, solve_s, wall, iters)
