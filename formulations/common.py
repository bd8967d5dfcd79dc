"""What the formulations share: problem data from a snapshot, conflict cliques, solver handling.

Solver handling (SOLVER-NOTES.md): every solve records solver, status, objective, bound, compile_s,
solve_s (wall clock around the solver call as well as the solver's own time) and iterations; a
solver that is not installed, raises, times out or ends in any status but "optimal" is recorded with
that status, and the caller falls back to a named baseline.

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

SOLVERS = ("clarabel", "osqp", "highs", "scs")
CVXPY_NAME = {"clarabel": "CLARABEL", "osqp": "OSQP", "highs": "HIGHS", "scs": "SCS"}


def installed_solvers() -> tuple[str, ...]:
    import cvxpy as cp

    have = set(cp.installed_solvers())
    return tuple(s for s in SOLVERS if CVXPY_NAME[s] in have)


@dataclass(frozen=True)
class LinkData:
    """A beam-illumination instance: the target links of one snapshot (or a toy)."""

    link: np.ndarray  # [n] link ids in the snapshot (or 0..n-1 for a toy)
    cell: np.ndarray  # [n] target cell of each link
    sat: np.ndarray  # [n] satellite row of each link
    rate_bits: np.ndarray  # [n] bits the link delivers over the snapshot if lit in every slot
    demand_bits: np.ndarray  # [cell] queued bits of each target cell (Snapshot.demand_bits)
    cliques: tuple  # cliques of mutually conflicting cells (arrays of cell indices, size >= 2)
    beams_per_sat: int
    n_cells: int

    @property
    def n(self) -> int:
        return int(self.link.size)

    def structure_key(self) -> tuple:
        """Everything the compiled problem's constants depend on (not the parameter values)."""
        return (self.n, self.n_cells, self.beams_per_sat, self.cell.tobytes(), self.sat.tobytes(),
                tuple(c.tobytes() for c in self.cliques))


def conflict_cliques(conflicts, cells: np.ndarray | None = None) -> tuple:
    """Cliques covering every edge of a conflict graph (CSR [cell, cell]): all triangles, plus the edges
    in no triangle. A clique row sum_{links in K} x <= 1 is tighter than the pairwise rows it covers
    (SOLVER-NOTES.md)."""
    g = conflicts.tocsr()
    n = g.shape[0]
    keep = np.zeros(n, dtype=bool)
    keep[np.arange(n) if cells is None else cells] = True
    kept = set(np.flatnonzero(keep))  # once (it was rebuilt for every cell: most of link_data's time)
    nb = [set(g.indices[g.indptr[i]:g.indptr[i + 1]]) & kept if keep[i] else set() for i in range(n)]
    out, covered = [], set()
    for i in range(n):
        for j in nb[i]:
            if j <= i:
                continue
            for k in nb[i] & nb[j]:
                if k > j:
                    out.append(np.array([i, j, k]))
                    covered |= {(i, j), (i, k), (j, k)}
    for i in range(n):
        for j in nb[i]:
            if j > i and (i, j) not in covered:
                out.append(np.array([i, j]))
    return tuple(out)


def link_data(snap, cfg) -> LinkData:
    """Instance of a snapshot with the heuristics' association and avoidance options (so comparisons stay
    fair): the serving link of every target cell (user_plane.association, baselines/hopping.py), its rate
    W SE(SNR) T without interference, the demand, and the conflict cliques of the avoidance rule as hard
    rows: ``strict``, adjacent cells of any satellites; ``intra_satellite``, adjacent cells of one satellite
    (a program cannot express "where the cycle allows"; its rows forbid what the heuristic only avoids);
    ``none``, no rows."""
    from lmcsn_opt.baselines.hopping import serving_links
    from lmcsn_opt.evaluate import spectral_efficiency

    sc = snap.scene
    nc = sc.n_cells
    serve = serving_links(snap, cfg)
    link = np.sort(serve[serve >= 0])
    rate = sc.bandwidth_hz * spectral_efficiency(snap.link_snr_lin[link], cfg) * cfg.time.snapshot_s
    demand = snap.demand_bits if snap.demand_bits is not None else np.full(sc.n_cells, np.inf)
    conf = sc.conflicts[:nc][:, :nc].tocoo()
    av = cfg.user_plane.avoidance
    if av == "none":
        keep = np.zeros(conf.nnz, dtype=bool)
    elif av == "intra_satellite":  # one serving link per cell: cells of the same serving satellite
        sat_of = -np.ones(nc, dtype=np.int64)
        sat_of[snap.link_cell[link]] = snap.link_row[link]
        keep = (sat_of[conf.row] == sat_of[conf.col]) & (sat_of[conf.row] >= 0)
    else:
        keep = np.ones(conf.nnz, dtype=bool)
    import scipy.sparse as sp

    conf = sp.csr_matrix((np.ones(int(keep.sum()), dtype=bool), (conf.row[keep], conf.col[keep])), shape=(nc, nc))
    return LinkData(link=link, cell=snap.link_cell[link].astype(np.int64), sat=snap.link_row[link].astype(np.int64),
                    rate_bits=rate, demand_bits=np.asarray(demand, dtype=float), cliques=conflict_cliques(conf),
                    beams_per_sat=cfg.service_beams.beams_per_satellite, n_cells=nc)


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
