"""The pure-Python beam-hopping frame (baselines/hopping.py before its slot loop was compiled), kept as
the oracle that hopping.cyclic_frame (kernels.cyclic_slots) is held against bit for bit."""

import numpy as np

from lmcsn_opt.baselines.hopping import aim_colours, avoids, neighbours


def cyclic_frame_reference(snap, links: np.ndarray, n_slots: int, avoidance: str, offset: int = 0,
                           prior: np.ndarray | None = None) -> np.ndarray:
    """hopping.cyclic_frame as it was, in Python: the same arguments, the same frame."""
    L = snap.n_links
    B = snap.scene.cfg.service_beams.beams_per_satellite
    alpha = np.zeros((n_slots, L), dtype=bool) if prior is None else prior[:n_slots].copy()
    links = np.asarray(links, dtype=np.int64)
    if links.size == 0 or n_slots == 0:
        return alpha
    col = aim_colours(snap)
    cell_of = snap.link_cell[links].astype(np.int64)
    row_of = snap.link_row[links].astype(np.int64)
    order = np.lexsort((cell_of, col[cell_of], row_of))
    sats = np.unique(row_of)
    bounds = np.r_[np.searchsorted(row_of[order], sats), order.size]
    link_l, cell_l, col_l = links.tolist(), cell_of.tolist(), col[cell_of].tolist()
    # per satellite: its cells by class, each class a cyclic queue of positions into links
    queues = [[[i for i in order[bounds[q]:bounds[q + 1]].tolist() if col_l[i] == k] for k in range(3)]
              for q in range(sats.size)]
    flat = [order[bounds[q]:bounds[q + 1]].tolist() for q in range(sats.size)]
    nxt = [[0, 0, 0] for _ in range(sats.size)]  # next position in each class queue
    head = [0] * sats.size  # next position in the flat queue (avoidance "none")
    nb = neighbours(snap)
    n_aim = snap.scene.n_cells + snap.scene.margin_cells.size
    owner = [-1] * n_aim  # satellite lighting each cell in the current slot
    used_all = np.array([np.bincount(snap.link_row[a], minlength=snap.sat_interf.size) for a in alpha])
    # satellites whose free budget covers all their cells in every slot light all of them all the time
    # (most background satellites): set at once, their cells owned in every slot
    prior_cells = np.zeros(n_aim, dtype=bool)
    if prior is not None:
        prior_cells[snap.link_cell[np.flatnonzero(alpha.any(axis=0))]] = True
    n_q = np.diff(bounds)
    static = (B - used_all.max(axis=0)[sats] >= n_q)
    static &= np.array([not prior_cells[cell_of[order[bounds[q]:bounds[q + 1]]]].any() for q in range(sats.size)])
    fixed = [-1] * n_aim
    for q in np.flatnonzero(static):
        sel = order[bounds[q]:bounds[q + 1]]
        alpha[:, links[sel]] = True
        for c in cell_of[sel].tolist():
            fixed[c] = int(sats[q])
    owner = list(fixed)
    active = np.flatnonzero(~static).tolist()
    p_rows = [snap.link_row[np.flatnonzero(a)].tolist() for a in (prior if prior is not None else [])]
    p_cells = [snap.link_cell[np.flatnonzero(a)].tolist() for a in (prior if prior is not None else [])]
    for f in range(n_slots):
        lit_now = []
        if prior is not None and f < len(p_cells):
            for c, r in zip(p_cells[f], p_rows[f]):
                owner[c] = r
                lit_now.append(c)
        used = used_all[f]
        for q in active:
            s = int(sats[q])
            m = min(B - int(used[s]), len(flat[q]))
            if m <= 0:
                continue
            chosen = []
            if m >= len(flat[q]):  # the budget covers every cell of the satellite: all of them
                for i in flat[q]:
                    if owner[cell_l[i]] < 0:
                        chosen.append(i)
                        owner[cell_l[i]] = s
            elif avoidance == "none":
                n = len(flat[q])
                for j in range(n):
                    if len(chosen) == m:
                        break
                    i = flat[q][(head[q] + j) % n]
                    if owner[cell_l[i]] < 0:
                        chosen.append(i)
                        owner[cell_l[i]] = s
                head[q] = (head[q] + m) % n
            else:
                k0 = (f + offset) % 3
                for k in (k0, (k0 + 1) % 3, (k0 + 2) % 3):  # the slot's class first, then the fill
                    cq = queues[q][k]
                    if not cq:
                        continue
                    for p in ((2,) if k == k0 else (0, 1, 2)):
                        if len(chosen) == m:
                            break
                        n = len(cq)
                        # the avoiding passes look a few cells ahead of the queue's head, not through all of it
                        span = n if p == 2 else min(n, 3 * (m - len(chosen)) + 6)
                        for j in range(span):
                            if len(chosen) == m:
                                break
                            i = cq[(nxt[q][k] + j) % n]
                            c = cell_l[i]
                            if owner[c] >= 0:
                                continue
                            if avoids(p, c, s, owner, nb):
                                chosen.append(i)
                                owner[c] = s
                    # the class's queue moves on past its cells lit in this slot (in turn: a cell passed
                    # over by the fill keeps its place)
                    picked = [i for i in chosen if col_l[i] == k]
                    if picked:
                        if k == k0:
                            nxt[q][k] = (nxt[q][k] + len(picked)) % len(cq)
                        else:
                            lead = nxt[q][k] % len(cq)
                            taken = set(picked)
                            j = 0
                            while j < len(cq) and cq[(lead + j) % len(cq)] in taken:
                                j += 1
                            nxt[q][k] = (lead + j) % len(cq)
                    if len(chosen) == m:
                        break
            for i in chosen:
                alpha[f, link_l[i]] = True
                lit_now.append(cell_l[i])
        for c in lit_now:
            owner[c] = fixed[c]
    return alpha
