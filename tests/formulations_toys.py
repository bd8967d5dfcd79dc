"""Small beam-illumination instances with known optima."""

import numpy as np

from lmcsn_opt.formulations.common import LinkData


def toy_2sat_4cell(demand_mbit=(5.0, 8.0, 4.0, 5.0)):
    """2 satellites (1 beam each), 4 cells; links: s0->c0 (10 Mbit if always lit), s0->c1 (8), s1->c1 (6),
    s1->c2 (4), s1->c3 (5); cells 1 and 2 conflict.

    Hand optimum of max_served with demands (5, 8, 4, 5): x0 = 0.5 fills cell 0 (10 Mbit per share,
    the best); the rest of satellite 0 goes to x1 = 0.5 (8 per share); the clique {1, 2} then leaves
    x2 + x3 <= 0.5 and satellite 1 has x2 + x3 + x4 <= 1: value 6 x2 + 4 x3 + 5 x4 is maximal at
    x2 = 0.5, x4 = 0.5. Served: 5 + (4 + 3) + 0 + 2.5 = 14.5 Mbit.
    Max-min satisfaction: x3 >= t and x4 >= t with x2 + x3 + x4 <= 1, and 8 x1 + 6 x2 >= 8 t with
    x1 + x2 + x3 <= 1: x1 = 1 - t, x2 = 0 gives 8 (1 - t) >= 8 t, so t* = 0.5."""
    return LinkData(link=np.arange(5), cell=np.array([0, 1, 1, 2, 3]), sat=np.array([0, 0, 1, 1, 1]),
                    rate_bits=np.array([10.0, 8.0, 6.0, 4.0, 5.0]) * 1e6,
                    demand_bits=np.asarray(demand_mbit) * 1e6, cliques=(np.array([1, 2]),), beams_per_sat=1,
                    n_cells=4)


def toy_random(seed, beams_per_sat=2, n_cells=12, n_sats=3):
    """A random instance: each cell seen by 1-2 satellites, cells on a line with neighbours conflicting."""
    rng = np.random.default_rng(seed)
    cell, sat = [], []
    for c in range(n_cells):
        for s in rng.choice(n_sats, size=rng.integers(1, 3), replace=False):
            cell.append(c)
            sat.append(s)
    cell, sat = np.array(cell), np.array(sat)
    cliques = tuple(np.array([c, c + 1]) for c in range(n_cells - 1) if rng.random() < 0.6)
    return LinkData(link=np.arange(cell.size), cell=cell, sat=sat, rate_bits=rng.uniform(1e6, 2e7, cell.size),
                    demand_bits=rng.uniform(0, 1e7, n_cells), cliques=cliques, beams_per_sat=beams_per_sat,
                    n_cells=n_cells)
