"""Compiled loops (numba): the per-slot scheduler loops of the evaluator, the hopping frame's slot loop and
balanced association, and the steered array gains of a snapshot's beams.

Each scheduling and hopping kernel does, operation for operation, what the pure-numpy reference next to its
caller does (inbeam.pf_schedule_reference), so the results are bit-identical: IEEE double arithmetic in the
same order, no fast-math (numba does not contract a * b + c into a fused multiply-add unless asked to).
steered_gains computes the array pattern in double precision and stores float32: its reference is
antenna.dirichlet_power, within float32 rounding. tests/test_kernels.py holds every kernel against its
reference on toys and on a paper snapshot.

Compiled on first use and cached on disk next to this module (``cache=True``), so a fresh install
compiles once (about 1.5 s per kernel on the 2-core machine, docs/PERFORMANCE.md) and every later process
loads the machine code; no build step is asked of the user. A run's chain processes compile the default
chain's loops ahead of their first call (warm_up), each starting with another loop, so that on a fresh install
they compile side by side instead of waiting for one another.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile

import numpy as np
from numba import njit
from numba import types as nb_types

try:
    import fcntl
except ImportError:  # not POSIX: no lock, each process compiles for itself
    fcntl = None


@contextlib.contextmanager
def compile_lock(name: str = "all", wait: bool = True):
    """Held while a process makes its first call of the compiled loop ``name``: the first process of a run to
    need a loop compiles it and writes numba's cache, the next ones wait and load that cache instead of
    compiling the same machine code side by side (a clean clone's main job: about 8 CPU-s less,
    docs/PERFORMANCE.md). One lock per loop, so two processes compile two loops at once (warm_up). An flock
    on a file in the temporary directory, released when the call returns or its process dies. Yields whether
    it holds the lock: with ``wait`` False it does not wait for a lock another process holds (yields False)."""
    if fcntl is None:
        yield True
        return
    path = os.path.join(tempfile.gettempdir(), f"lmcsn-numba-compile-{os.getuid()}-{name}.lock")
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    except OSError:  # an unusable temporary directory: compile without the lock
        yield True
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)


def compiled_once(dispatcher):
    """A compiled loop called from Python whose first call in this process runs under its compile_lock (later
    calls go straight to the machine code). Returns a plain function with the loop's name and docstring; the
    numba dispatcher stays at ``.dispatcher`` (to call from other compiled loops)."""
    first = [True]
    name = dispatcher.py_func.__name__

    @functools.wraps(dispatcher.py_func)
    def call(*args):
        if first[0]:
            with compile_lock(name):
                out = dispatcher(*args)
            first[0] = False
            return out
        return dispatcher(*args)

    call.dispatcher = dispatcher
    return call


def _arrays(text: str) -> tuple:
    """numba argument types from a compact spec: 'f1 s2 i1 u2 b2 s2r i f s b' (C-contiguous arrays of float64
    / float32 / int64 / uint64 / bool of 1 to 3 dimensions, writable, or read-only with a trailing r (a snapshot's
    arrays); int64, float64, float32, bool scalars)."""
    scalar = {"f": nb_types.float64, "s": nb_types.float32, "i": nb_types.int64, "u": nb_types.uint64,
              "b": nb_types.boolean}
    return tuple(scalar[t[0]] if len(t) == 1 else nb_types.Array(scalar[t[0]], int(t[1]), "C", readonly=t.endswith("r"))
                 for t in text.split())


# The argument types each loop of the default chain (round robin, proportional fair) is called with, to compile
# them ahead of their first call (warm_up). tests/test_kernels.py checks that a run calls them with exactly these
# (a call with other types compiles another specialisation on the spot, correct but slower).
SIGNATURES = {
    "pf_events": "f2 i1 i1 i1 i1 f1 f1 i f f f f1 f1",
    "cyclic_slots": "i i i b i1 i1 i2 i1 i1 i1 i1 i1 i1 i1 i2 i1 i1 i1 i1 b2",
    "balanced_assignment": "i1 i1 f1 i",
    "steered_gains": "f2 f2 i i s1 s1 f1 i1 s2 s2",
    "weighted_rows": "s2 s2 s2",
    "point_interference": "i1 i1 s1 s1 f2 f1 s2 u2 u2 i2 s2r s2r s s s i1r i1r i1r f3r s2r s2 i i f3",
    "multiple_angles": "f2 f2 i f3 i",
    "pf_equilibrium": "f3 f2 f i f2",
}


def warm_up(first: int = 0) -> None:
    """Compile, or load from numba's cache, every loop of SIGNATURES for its declared argument types, each
    under its compile_lock: first, going round from the ``first``-th (modulo their number), every loop whose
    lock is free; then the others, waiting for the process that compiles them and loading its cache. A run's
    chain processes warm up at once, so on a clean install each compiles its share of the loops instead of one
    compiling while the others wait (docs/PERFORMANCE.md)."""
    names = list(SIGNATURES)
    k = first % len(names)
    later = []
    for name in names[k:] + names[:k]:
        with compile_lock(name, wait=False) as held:
            if held:
                globals()[name].dispatcher.compile(_arrays(SIGNATURES[name]))
            else:
                later.append(name)
    for name in later:
        with compile_lock(name):
            globals()[name].dispatcher.compile(_arrays(SIGNATURES[name]))


@compiled_once
@njit(cache=True, nogil=True)
def pf_cells(rate, cell_start, remaining, avg, n_slots, slot_s, decay, inv_tc, served, active):
    """Proportional fair in every cell over n_slots slots; cells do not interact, so each cell's UEs
    (the contiguous range cell_start[c]:cell_start[c + 1] of the UE axis) run through all the slots in
    turn. Per slot t (frame slot t mod F): every UE with data counts an active slot; every UE's average
    decays; the UE with data and the largest rate / average among those with a non-zero rate wins (the
    first on ties) and is served min(rate * slot, remaining) bits; its average gains served rate / t_c.
    rate [F, ue]; remaining, avg, served, active [ue] are updated in place."""
    F = rate.shape[0]
    n_cells = cell_start.size - 1
    lit = np.zeros(F, dtype=np.bool_)
    for c in range(n_cells):
        a, b = cell_start[c], cell_start[c + 1]
        for f in range(F):  # frame slots in which some UE of the cell has a rate
            lit[f] = False
            for i in range(a, b):
                if rate[f, i] > 0:
                    lit[f] = True
                    break
        for t in range(n_slots):
            f = t % F
            if not lit[f]:  # no winner possible: only the counts and the decay
                for i in range(a, b):
                    active[i] += 1.0 if remaining[i] > 0 else 0.0
                for i in range(a, b):
                    avg[i] *= decay
                continue
            best = 0.0
            win = -1
            for i in range(a, b):
                has = remaining[i] > 0
                if has:
                    active[i] += 1.0
                avg[i] *= decay
                r = rate[f, i]
                if has and r > 0:
                    m = r / avg[i]
                    if m > best:
                        best = m
                        win = i
            if win >= 0:
                bits = min(rate[f, win] * slot_s, remaining[win])
                remaining[win] -= bits
                served[win] += bits
                avg[win] += (bits / slot_s) * inv_tc


@njit(cache=True, nogil=True)
def _avoids(p, c, s, owner, nb_ptr, nb_idx):
    """Avoidance pass p for cell c of satellite s (hopping.avoids): 0, no adjacent cell lit; 1, none lit
    by s; 2, any."""
    if p == 0:
        for x in range(nb_ptr[c], nb_ptr[c + 1]):
            if owner[nb_idx[x]] >= 0:
                return False
        return True
    if p == 1:
        for x in range(nb_ptr[c], nb_ptr[c + 1]):
            if owner[nb_idx[x]] == s:
                return False
        return True
    return True


@compiled_once
@njit(cache=True, nogil=True)
def cyclic_slots(n_slots, offset, B, mode_none, order, bounds, cls_start, active, sats, cell_l, col_l, link_l,
                 nb_ptr, nb_idx, used_all, prior_ptr, prior_cells, prior_rows, fixed, alpha):
    """The slot loop of hopping.cyclic_frame over its active (not always-on) satellites, step for step.

    Satellite q's queue is order[bounds[q]:bounds[q + 1]] (positions into the links, by colour class then
    cell); its class-k queue is order[cls_start[q, k]:cls_start[q, k + 1]]. owner [aim_cell] starts as
    ``fixed`` (cells of the always-on satellites) and holds the satellite lighting each cell in the slot.
    prior_* : the beams already lit in each slot (CSR by slot). alpha [slot, link] is set in place."""
    n_q = bounds.size - 1
    nxt = np.zeros((n_q, 3), dtype=np.int64)
    head = np.zeros(n_q, dtype=np.int64)
    owner = fixed.copy()
    lit_now = np.empty(fixed.size + prior_cells.size + order.size, dtype=np.int64)
    chosen = np.empty(order.size, dtype=np.int64)
    mark = np.full(order.size, -1, dtype=np.int64)  # position i -> stamp of the (slot, satellite) that chose it
    n_prior = prior_ptr.size - 1
    stamp = 0
    for f in range(n_slots):
        n_lit = 0
        if f < n_prior:
            for x in range(prior_ptr[f], prior_ptr[f + 1]):
                owner[prior_cells[x]] = prior_rows[x]
                lit_now[n_lit] = prior_cells[x]
                n_lit += 1
        for qa in range(active.size):
            q = active[qa]
            s = sats[q]
            a, b = bounds[q], bounds[q + 1]
            nf = b - a
            m = min(B - used_all[f, s], nf)
            if m <= 0:
                continue
            n_ch = 0
            stamp += 1
            if m >= nf:  # the budget covers every cell of the satellite: all of them
                for j in range(a, b):
                    i = order[j]
                    if owner[cell_l[i]] < 0:
                        chosen[n_ch] = i
                        n_ch += 1
                        owner[cell_l[i]] = s
            elif mode_none:
                for j in range(nf):
                    if n_ch == m:
                        break
                    i = order[a + (head[q] + j) % nf]
                    if owner[cell_l[i]] < 0:
                        chosen[n_ch] = i
                        n_ch += 1
                        owner[cell_l[i]] = s
                head[q] = (head[q] + m) % nf
            else:
                k0 = (f + offset) % 3
                for kk in range(3):
                    k = (k0 + kk) % 3
                    qa0, qb0 = cls_start[q, k], cls_start[q, k + 1]
                    n = qb0 - qa0
                    if n == 0:
                        continue
                    first_ch = n_ch
                    for p in range(0 if k != k0 else 2, 3):
                        if n_ch == m:
                            break
                        left = m - n_ch
                        span = n if p == 2 else min(n, 3 * left + 6)
                        for j in range(span):
                            if n_ch == m:
                                break
                            i = order[qa0 + (nxt[q, k] + j) % n]
                            c = cell_l[i]
                            if owner[c] >= 0:
                                continue
                            if _avoids(p, c, s, owner, nb_ptr, nb_idx):
                                chosen[n_ch] = i
                                n_ch += 1
                                owner[c] = s
                                mark[i] = stamp
                    n_picked = n_ch - first_ch
                    if n_picked > 0:
                        if k == k0:
                            nxt[q, k] = (nxt[q, k] + n_picked) % n
                        else:
                            lead = nxt[q, k] % n
                            j = 0
                            while j < n and mark[order[qa0 + (lead + j) % n]] == stamp:
                                j += 1
                            nxt[q, k] = (lead + j) % n
                    if n_ch == m:
                        break
            for x in range(n_ch):
                i = chosen[x]
                alpha[f, link_l[i]] = True
                lit_now[n_lit] = cell_l[i]
                n_lit += 1
        for x in range(n_lit):
            owner[lit_now[x]] = fixed[lit_now[x]]


@njit(cache=True, nogil=True)
def _sift_down(heap, a, b, key, j=0):
    """Restore the min-heap heap[a:b] (UE indices ordered by (key[i], i)) below position j (the root by
    default, after its key grew)."""
    n = b - a
    while True:
        l = 2 * j + 1
        if l >= n:
            return
        r = l + 1
        c = l
        if r < n:
            il, ir = heap[a + l], heap[a + r]
            if key[ir] < key[il] or (key[ir] == key[il] and ir < il):
                c = r
        ij, ic = heap[a + j], heap[a + c]
        if key[ic] < key[ij] or (key[ic] == key[ij] and ic < ij):
            heap[a + j] = ic
            heap[a + c] = ij
            j = c
        else:
            return


@compiled_once
@njit(cache=True, nogil=True)
def pf_events(rate_g, cell_gstart, group_ustart, group_live, heap, scaled_avg, remaining, n_slots, slot_s, decay,
              inv_tc, served, active):
    """Proportional fair over n_slots slots, event by event: the scheduler of pf_cells (the same winners),
    without touching every UE in every slot.

    UEs at one sample point of a cell (a group g) have the same rate rate_g[f, g] in every frame slot.
    Every UE's average decays by the same factor each slot, so the averages are kept as scaled_avg
    R_i / decay^t (only the winner's changes in a slot) and the PF winner of a group is its UE with data
    with the smallest scaled average (ties: the lowest index): the top of the group's heap, the first
    group_live[g] entries of heap[group_ustart[g]:group_ustart[g + 1]] (the group's UEs with data, in any
    order: heapified here; UEs without data follow them). The cell's winner is the group top with the
    largest rate / average (ties: the lowest index), as in pf_cells; it is served min(rate * slot,
    remaining) bits and leaves its heap when its data runs out. Groups of cell c are
    cell_gstart[c]:cell_gstart[c + 1]. scaled_avg [ue] (initial averages) ends as the final averages;
    served and active (slots with data) [ue] are set; remaining [ue] is consumed."""
    F = rate_g.shape[0]
    inv_d = 1.0 / decay
    n_cells = cell_gstart.size - 1
    lit = np.zeros(F, dtype=np.bool_)
    gend = np.empty(group_live.size, dtype=np.int64)
    for c in range(n_cells):
        g0, g1 = cell_gstart[c], cell_gstart[c + 1]
        for g in range(g0, g1):  # heapify each group's UEs with data by (average, index)
            a = group_ustart[g]
            gend[g] = a + group_live[g]
            for x in range(a, group_ustart[g + 1]):
                active[heap[x]] = n_slots if x < gend[g] else 0
            for j in range((gend[g] - a) // 2 - 1, -1, -1):
                _sift_down(heap, a, gend[g], scaled_avg, j)
        for f in range(F):  # frame slots in which the cell is lit
            lit[f] = False
            for g in range(g0, g1):
                if rate_g[f, g] > 0:
                    lit[f] = True
                    break
        inv_e = 1.0  # 1 / decay^(slots so far)
        for t in range(n_slots):
            f = t % F
            inv_e *= inv_d
            if inv_e > 1e150:  # re-base: the scaled averages become the true ones (order unchanged)
                e = 1.0 / inv_e
                for x in range(group_ustart[g0], group_ustart[g1]):
                    scaled_avg[heap[x]] *= e
                inv_e = 1.0
            if not lit[f]:
                continue
            best = 0.0
            win = -1
            wg = -1
            for g in range(g0, g1):
                r = rate_g[f, g]
                if r > 0 and gend[g] > group_ustart[g]:
                    i = heap[group_ustart[g]]
                    m = r / scaled_avg[i]
                    if m > best or (m == best and win >= 0 and i < win):
                        best = m
                        win = i
                        wg = g
            if win >= 0:
                a = group_ustart[wg]
                bits = min(rate_g[f, wg] * slot_s, remaining[win])
                remaining[win] -= bits
                served[win] += bits
                scaled_avg[win] += ((bits / slot_s) * inv_tc) * inv_e
                if remaining[win] > 0:
                    _sift_down(heap, a, gend[wg], scaled_avg)
                else:  # its data ran out in this slot: out of the heap
                    active[win] = t + 1
                    last = gend[wg] - 1
                    heap[a] = heap[last]
                    heap[last] = win
                    gend[wg] = last
                    _sift_down(heap, a, last, scaled_avg)
        e = 1.0 / inv_e
        for x in range(group_ustart[g0], group_ustart[g1]):
            scaled_avg[heap[x]] *= e


@compiled_once
@njit(cache=True, nogil=True)
def share_slots(rate, shares, remaining, n_slots, slot_s, served, active):
    """Static band shares over n_slots slots (inbeam.share_schedule): each UE with data gets share x its lit
    beam's rate in every slot (frame slot t mod F); UE by UE, the same operations in the same order as the
    numpy slot loop (inbeam.share_schedule_reference), so bit-identical. rate [F, ue]; remaining, served,
    active [ue] updated in place."""
    F = rate.shape[0]
    for i in range(shares.size):
        rem = remaining[i]
        got = served[i]
        act = active[i]
        for t in range(n_slots):
            if rem > 0:
                act += 1.0
                b = rate[t % F, i] * shares[i] * slot_s
                if b > rem:
                    b = rem
                rem -= b
                got += b
        remaining[i] = rem
        served[i] = got
        active[i] = act


@compiled_once
@njit(cache=True, nogil=True)
def balanced_assignment(ptr, sat, cost, n_sats):
    """The min-cost assignment of hopping.balanced_links by successive shortest paths: each cell on one of
    its links, the k-th cell of a satellite costing k, plus the links' own ``cost`` (a tie-break summing to
    less than 1/2). The links of cell c are ptr[c]:ptr[c + 1] (satellite ``sat``, cost ``cost``).

    Cells are added one at a time, each along the cheapest path that ends on a satellite's next unit: the
    cell takes a link, and the satellites on the way hand one of their cells each to the next satellite
    (arc s -> s2: the cheapest cost change of moving one of s's cells to s2). Adding a cell along a
    shortest path keeps the partial assignment optimal for the cells added so far (the Hungarian
    method's invariant), so the last one is optimal. Shortest paths by Bellman-Ford over the satellites
    (the arcs may be negative; the residual graph of an optimal assignment has no negative cycle).
    Returns [cell] the position of its link (-1: a cell without links)."""
    n_cells = ptr.size - 1
    assign = -np.ones(n_cells, dtype=np.int64)
    cell_of = np.empty(sat.size, dtype=np.int64)
    for c in range(n_cells):
        for k in range(ptr[c], ptr[c + 1]):
            cell_of[k] = c
    load = np.zeros(n_sats, dtype=np.float64)
    w = np.empty((n_sats, n_sats), dtype=np.float64)
    w_link = np.empty((n_sats, n_sats), dtype=np.int64)
    dist = np.empty(n_sats, dtype=np.float64)
    pred_sat = np.empty(n_sats, dtype=np.int64)
    pred_link = np.empty(n_sats, dtype=np.int64)
    done = np.empty(n_cells, dtype=np.int64)
    n_done = 0
    for c in range(n_cells):
        if ptr[c] == ptr[c + 1]:
            continue
        w[:, :] = np.inf
        for j in range(n_done):  # the arcs between satellites through the cells placed so far
            c2 = done[j]
            a = assign[c2]
            s = sat[a]
            for k in range(ptr[c2], ptr[c2 + 1]):
                s2 = sat[k]
                if s2 != s:
                    v = cost[k] - cost[a]
                    if v < w[s, s2]:
                        w[s, s2] = v
                        w_link[s, s2] = k
        dist[:] = np.inf
        pred_sat[:] = -1
        for k in range(ptr[c], ptr[c + 1]):
            if cost[k] < dist[sat[k]]:
                dist[sat[k]] = cost[k]
                pred_link[sat[k]] = k
        for _ in range(n_sats):
            changed = False
            for s in range(n_sats):
                if dist[s] == np.inf:
                    continue
                for s2 in range(n_sats):
                    v = dist[s] + w[s, s2]
                    if v < dist[s2]:
                        dist[s2] = v
                        pred_sat[s2] = s
                        pred_link[s2] = w_link[s, s2]
                        changed = True
            if not changed:
                break
        best = -1
        best_v = np.inf
        for s in range(n_sats):
            v = dist[s] + load[s] + 1.0
            if v < best_v:
                best_v = v
                best = s
        load[best] += 1.0
        s = best
        for _ in range(n_sats):  # back along the path: each cell on it moves to the next satellite
            k = pred_link[s]
            assign[cell_of[k]] = k
            if pred_sat[s] < 0:
                break
            s = pred_sat[s]
        done[n_done] = c
        n_done += 1
    return assign


def angle_tables(x: np.ndarray, y: np.ndarray, half_k: float, nx: int, ny: int) -> np.ndarray:
    """float64 [8, len(x)] sin a, cos a, sin nx a, cos nx a, sin b, cos b, sin ny b, cos ny b of a = half_k x,
    b = half_k y: the sines and cosines steered_gains combines. Computed by numpy (not in the compiled loop,
    whose sine would be the process's libm symbol, which can differ with the libraries loaded: a run in
    another process must give the same bits)."""
    a = half_k * np.asarray(x, dtype=np.float64)
    b = half_k * np.asarray(y, dtype=np.float64)
    return np.stack([np.sin(a), np.cos(a), np.sin(nx * a), np.cos(nx * a),
                     np.sin(b), np.cos(b), np.sin(ny * b), np.cos(ny * b)])


def point_angle_tables(x: np.ndarray, y: np.ndarray, half_k: float, nx: int, ny: int) -> np.ndarray:
    """float64 [pair, 8, point]: angle_tables' eight values for the directions x[q, p], y[q, p] ([pair, point]),
    a pair's points side by side for each value (as point_interference reads them). sin and cos of a = half_k x
    and b = half_k y by numpy, those of nx a and ny b by de Moivre, (cos a + i sin a)^n (multiple_angles:
    products only, at half the cost of four more sines and cosines; within 1e-14 of them)."""
    a = half_k * np.asarray(x, dtype=np.float64)
    b = half_k * np.asarray(y, dtype=np.float64)
    out = np.empty((a.shape[0], 8, a.shape[1]))
    for col, ang, n in ((0, a, nx), (4, b, ny)):
        multiple_angles(np.sin(ang), np.cos(ang), n, out, col)
    return out


@compiled_once
@njit(cache=True, nogil=True)
def multiple_angles(sin_x, cos_x, n, tables, col):
    """tables[:, col:col + 4] = sin x, cos x, sin(n x), cos(n x) from sin_x, cos_x [pair, point] (tables
    [pair, 8, point]; n >= 1): the last two the imaginary and real parts of (cos x + i sin x)^n by squaring
    and multiplying."""
    for q in range(sin_x.shape[0]):
        for p in range(sin_x.shape[1]):
            br, bi = cos_x[q, p], sin_x[q, p]  # the base cos x + i sin x
            tables[q, col, p] = bi
            tables[q, col + 1, p] = br
            rr, ri = 1.0, 0.0
            e = n
            while e > 0:
                if e & 1:
                    rr, ri = rr * br - ri * bi, rr * bi + ri * br
                e >>= 1
                if e > 0:
                    br, bi = br * br - bi * bi, 2.0 * br * bi
            tables[q, col + 2, p] = ri
            tables[q, col + 3, p] = rr


@compiled_once
@njit(cache=True, nogil=True, error_model="numpy")  # no zero-division check (none can occur): the loop vectorises
def steered_gains(beam, direction, nx, ny, elem, rx_scale, power, cols, gain, rx):
    """Transmit gain and received power over noise of the beams of one planar array steered to (u0[i], v0[i])
    toward the directions (du[j], dv[j]), stored in column cols[j]:
        gain[i, cols[j]] = elem[j] D_nx(a_j - a0_i) D_ny(b_j - b0_i),
        rx[i, cols[j]] = gain[i, cols[j]] rx_scale[j] power[i],
    with a = half_k u, b = half_k v and D_n(a) = [sin(n a) / (n sin a)]^2, 1 where |sin a| < 1e-6
    (antenna.dirichlet_power). ``beam`` = angle_tables(u0, v0, ...) [8, rows], ``direction`` =
    angle_tables(du, dv, ...) [8, columns]. In double precision by the angle-difference identity
    sin(x - y) = sin x cos y - cos x sin y (a few products per entry, no sine), then stored as float32 (gain,
    rx [rows, ...]; a gain of shape (0, 0) is not filled). tests/test_kernels.py holds it against
    antenna.dirichlet_power in double precision."""
    m, n = beam.shape[1], direction.shape[1]
    sx, cx, snx, cnx = direction[0], direction[1], direction[2], direction[3]
    sy, cy, sny, cny = direction[4], direction[5], direction[6], direction[7]
    with_gain = gain.shape[0] > 0
    row = np.empty(n)
    for i in range(m):
        s0, c0, sn0, cn0 = beam[0, i], beam[1, i], beam[2, i], beam[3, i]
        t0, d0, tn0, dn0 = beam[4, i], beam[5, i], beam[6, i], beam[7, i]
        p = np.float64(power[i])
        for j in range(n):  # selects and one division, no branch: the loop vectorises
            s = sx[j] * c0 - cx[j] * s0  # sin(a - a0)
            t = sy[j] * d0 - cy[j] * t0  # sin(b - b0)
            small_s = abs(s) < 1e-6
            small_t = abs(t) < 1e-6
            num = (1.0 if small_s else snx[j] * cn0 - cnx[j] * sn0) * (1.0 if small_t else sny[j] * dn0 - cny[j] * tn0)
            den = (1.0 if small_s else nx * s) * (1.0 if small_t else ny * t)
            r = num / den
            row[j] = r * r * np.float64(elem[j])
        if with_gain:
            for j in range(n):
                gain[i, cols[j]] = row[j]
        for j in range(n):
            rx[i, cols[j]] = row[j] * np.float64(rx_scale[j]) * p


LINK_BLOCK = 32  # weighted_rows: links summed in float32 before their sum joins the double-precision total


@compiled_once
@njit(cache=True, nogil=True)
def weighted_rows(weight, rows, out):
    """out[f, :] = sum over l of weight[f, l] rows[l, :] (weight [F, L], rows [L, C], out [F, C], float32):
    the received power of every frame slot's lit beams at every cell. The links in blocks of LINK_BLOCK in
    ascending order: a block's terms summed in float32 (weight x row, a zero weight skipped), each block's sum
    added into a double-precision total, stored as float32 (3e-7 relative from the double-precision sum on a
    paper frame, against 1e-6 for a BLAS product, at about half the cost of summing in double precision). The
    same order whatever the machine's threads: a BLAS product's summation order depends on its thread count,
    so its float32 sums did on the process (1 thread under the CLI, more under the Python API)."""
    n_f, n_l = weight.shape
    n_c = rows.shape[1]
    acc = np.zeros((n_f, n_c))
    part = np.empty(n_c, dtype=np.float32)
    for k0 in range(0, n_l, LINK_BLOCK):
        k1 = min(k0 + LINK_BLOCK, n_l)
        for f in range(n_f):
            used = False
            for k in range(k0, k1):
                x = weight[f, k]
                if x != 0.0:
                    if used:
                        for c in range(n_c):
                            part[c] += x * rows[k, c]
                    else:
                        for c in range(n_c):
                            part[c] = x * rows[k, c]
                        used = True
            if used:
                for c in range(n_c):
                    acc[f, c] += part[c]
    for f in range(n_f):
        for c in range(n_c):
            out[f, c] = acc[f, c]


@njit(cache=True, nogil=True, error_model="numpy")
def _steered_power(beam, k, tables, q, p, nx, ny):
    """D_nx(a - a0_k) D_ny(b - b0_k) of beam k (row k of ``beam`` [beam, 8]: its angle_tables column) toward
    point p of pair q (tables [pair, 8, point], point_angle_tables), in double precision: steered_gains'
    operations for one entry."""
    s = tables[q, 0, p] * beam[k, 1] - tables[q, 1, p] * beam[k, 0]  # sin(a - a0)
    t = tables[q, 4, p] * beam[k, 5] - tables[q, 5, p] * beam[k, 4]  # sin(b - b0)
    small_s = abs(s) < 1e-6
    small_t = abs(t) < 1e-6
    num = ((1.0 if small_s else tables[q, 2, p] * beam[k, 3] - tables[q, 3, p] * beam[k, 2])
           * (1.0 if small_t else tables[q, 6, p] * beam[k, 7] - tables[q, 7, p] * beam[k, 6]))
    den = (1.0 if small_s else nx * s) * (1.0 if small_t else ny * t)
    r = num / den
    return r * r


# the index of a uint64's lowest set bit by one multiply: bit i times this de Bruijn sequence has i's own top 6 bits
DE_BRUIJN_64 = np.uint64(0x03F79D71B4CB0A89)
DE_BRUIJN_INDEX = np.empty(64, dtype=np.int64)
DE_BRUIJN_INDEX[(np.left_shift(np.uint64(1), np.arange(64, dtype=np.uint64)) * DE_BRUIJN_64) >> np.uint64(58)] = \
    np.arange(64)


@compiled_once
@njit(cache=True, nogil=True, error_model="numpy")
def point_interference(row_ptr, row_link, u0, v0, beam, power, weight, link_slots, lit_slots, serve_index, dir_u,
                       dir_v, width_u, width_v, lim, cell_ptr, cell_pair, pair_row, tables, scale, centre_rows, nx, ny,
                       acc):
    """The interference at the UE sample points, as corrections to the one at the cell centres. For every target
    cell c, every (satellite, cell) pair q of it (cell_pair[cell_ptr[c]:cell_ptr[c + 1]], satellite row
    s = pair_row[q]: a sample point or the centre sees s), every lit beam k of s (row_link[row_ptr[s]:row_ptr[s +
    1]]; steered to (u0[k], v0[k]), angle tables beam[k] [beam, 8], conducted power power[k], weight[k, f] in
    frame slot f: its power share; 1 where ``weight`` is empty) near c (|dir_u[s, c] - u0[k]| width_u < lim and
    the same in v, float32 as Snapshot.near_pairs: the main lobe and the first lim - 1 side lobes), and every
    slot f in which the beam is lit and lights c with another beam (the bits of link_slots[k] & lit_slots[c], bit
    f % 64 of word f // 64, and serve_index[c, f] != k):
        acc[c, f, p] += weight[k, f] x (beam k at point p of c  -  centre_rows[k, c]),
    the first term by _steered_power (snapshot.point_rx computes the same in numpy). The other (beam, cell)
    pairs are taken at the centre (as the centre model has them: no correction); those of no pair are 0 at the
    centre and at the points. Cell by cell (its acc[c] stays in cache), the satellites and their beams in
    ascending order, in double precision (acc [cell, slot, point or more], zeroed by the caller): the same sums
    whatever the process."""
    n_p = scale.shape[1]  # sample points per cell
    n_acc = acc.shape[2]  # n_p or more (padded to whole vectors: the extra entries get 0)
    n_w = link_slots.shape[1]
    delta = np.zeros(n_acc)
    shared = weight.shape[0] > 0
    one = np.uint64(1)
    shift = np.uint64(58)
    for c in range(dir_u.shape[1]):
        lit = False
        for i in range(n_w):
            if lit_slots[c, i] != 0:
                lit = True
        if not lit:
            continue
        for ii in range(cell_ptr[c], cell_ptr[c + 1]):
            q = cell_pair[ii]
            s = pair_row[q]
            du, dv = dir_u[s, c], dir_v[s, c]
            for jj in range(row_ptr[s], row_ptr[s + 1]):
                k = row_link[jj]
                if not (abs(du - u0[k]) * width_u < lim and abs(dv - v0[k]) * width_v < lim):
                    continue
                done = False
                for i in range(n_w):
                    m = link_slots[k, i] & lit_slots[c, i]
                    while m != 0:
                        low = m & (~m + one)
                        m ^= low
                        f = i * 64 + DE_BRUIJN_INDEX[(low * DE_BRUIJN_64) >> shift]
                        if serve_index[c, f] == k:
                            continue
                        if not done:
                            r0 = np.float64(centre_rows[k, c])
                            for p in range(n_p):
                                delta[p] = _steered_power(beam, k, tables, q, p, nx, ny) * np.float64(scale[q, p]) \
                                    * power[k] - r0
                            done = True
                        if shared:
                            w = np.float64(weight[k, f])
                            for p in range(n_acc):
                                acc[c, f, p] += w * delta[p]
                        else:
                            for p in range(n_acc):
                                acc[c, f, p] += delta[p]


# pf_equilibrium stops when no group's rate moves by more than PF_EQUILIBRIUM_TOL (relative) in a round, or after
# PF_EQUILIBRIUM_MAX_ROUNDS: on paper frames the capacity within 1.2e-4 of the converged one, 99 % of the groups
# within 1.4 % (the slowest 3 %), 60-120 ms a frame (proportional response converges slowly near ties)
PF_EQUILIBRIUM_TOL = 1e-5
PF_EQUILIBRIUM_MAX_ROUNDS = 100


@compiled_once
@njit(cache=True, nogil=True)
def pf_equilibrium(rate, count, tol, max_rounds, out):
    """The long-run rates of proportional fair with every UE backlogged and rates that repeat with the frame:
    per cell, the time shares x[g, f] of its (sample point) groups g in frame slot f maximising
    sum_g count[g] log(sum_f x[g, f] rate[g, f]) with sum_g x[g, f] <= 1 (Kelly 1997: PF's optimum; the
    Eisenberg-Gale program of a linear Fisher market, the groups buying slot time with budgets count[g]).
    Solved by proportional response (Wu and Zhang, STOC 2007; Zhang, ICALP 2009): bids b[g, f], slot prices
    p[f] = sum_g b[g, f], shares x = b / p, new bids b[g, f] = count[g] x[g, f] rate[g, f] / u[g] with
    u[g] = sum_f x[g, f] rate[g, f], from equal time shares among the UEs with a non-zero rate, until no u
    moves by more than ``tol`` (relative) or ``max_rounds`` rounds (the evaluator's: PF_EQUILIBRIUM_TOL and
    PF_EQUILIBRIUM_MAX_ROUNDS); over the slots in
    which some group of the cell has a rate. rate [cell, group, slot] (bit/s; 0 where the group gets nothing or
    the cell is dark), count [cell, group] UEs; out[cell, group] = u: the group's total rate summed over the
    frame's slots (bit/s x slots)."""
    n_c, n_g, n_f = rate.shape
    r = np.zeros((n_g, n_f))
    x = np.zeros((n_g, n_f))
    u = np.zeros(n_g)
    for c in range(n_c):
        # the cell's slots with a rate, its groups with UEs: r[:n, :m]
        m = 0
        for f in range(n_f):
            any_on = False
            for g in range(n_g):
                if rate[c, g, f] > 0.0 and count[c, g] > 0.0:
                    any_on = True
            if any_on:
                for g in range(n_g):
                    r[g, m] = rate[c, g, f] if count[c, g] > 0.0 else 0.0
                m += 1
        for g in range(n_g):
            out[c, g] = 0.0
        if m == 0:
            continue
        for f in range(m):  # equal time shares among the UEs with a rate
            n_on = 0.0
            for g in range(n_g):
                if r[g, f] > 0.0:
                    n_on += count[c, g]
            for g in range(n_g):
                x[g, f] = count[c, g] / n_on if r[g, f] > 0.0 else 0.0
        for g in range(n_g):
            u[g] = 0.0
            for f in range(m):
                u[g] += x[g, f] * r[g, f]
        for _ in range(max_rounds):
            for f in range(m):  # the bids and, normalised by the slot's price, the new shares
                price = 0.0
                for g in range(n_g):
                    b = count[c, g] * x[g, f] * r[g, f] / u[g] if u[g] > 0.0 else 0.0
                    x[g, f] = b
                    price += b
                for g in range(n_g):
                    x[g, f] = x[g, f] / price if price > 0.0 else 0.0
            moved = 0.0
            for g in range(n_g):
                new = 0.0
                for f in range(m):
                    new += x[g, f] * r[g, f]
                if u[g] > 0.0:
                    moved = max(moved, abs(new - u[g]) / u[g])
                u[g] = new
            if moved <= tol:
                break
        for g in range(n_g):
            out[c, g] = u[g]
