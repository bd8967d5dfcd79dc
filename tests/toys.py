"""Hand-checkable toy studies shared by the tests."""

# a few res-4 cells within 0.3 deg of (0 N, 0 E): isotropic elements, no shadow fading, no gaseous
# absorption, broadcast cells = service cells, no margin ring, no hotspots, one sample point per cell
EQUATOR_TOY = """
[radio]
element_pattern = "isotropic"
shadow_fading = "none"
atmospheric_model = "none"
[service_beams]
h3_resolution = 4
[broadcast_beams]
h3_resolution = 4
[area]
lat_min_deg = -0.3
lat_max_deg = 0.3
lon_min_deg = -0.3
lon_max_deg = 0.3
interference_margin_km = 0.0
[cells]
n_hotspots = 0
sample_resolution_offset = 0
"""


def random_links(rng, n_cells: int, n_sats: int, per_cell: int, by_satellite: bool = False):
    """Candidate links of a toy: each cell on per_cell distinct random satellites. Returns (rows, cells)
    [link], cell by cell, or sorted by satellite (as Snapshot links are) with by_satellite."""
    import numpy as np

    rows, cells = [], []
    for c in range(n_cells):
        for r in rng.choice(n_sats, size=min(per_cell, n_sats), replace=False):
            rows.append(r)
            cells.append(c)
    rows, cells = np.array(rows), np.array(cells)
    if by_satellite:
        srt = np.lexsort((cells, rows))
        rows, cells = rows[srt], cells[srt]
    return rows, cells


def small_paper_study(path, extra: str = ""):
    """studies/paper.toml over a 4 x 4 deg box (about 100 service cells) with 2 warm-up snapshots instead of 6,
    written to ``path`` with ``extra`` TOML appended; returns ``path``."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "studies" / "paper.toml").read_text()
    for old, new in (("lat_min_deg = 25.0", "lat_min_deg = 31.0"), ("lat_max_deg = 45.0", "lat_max_deg = 35.0"),
                     ("lon_min_deg = 90.0", "lon_min_deg = 98.0"), ("lon_max_deg = 110.0", "lon_max_deg = 102.0"),
                     ("slot_s = 0.001", "warmup_snapshots = 2\nslot_s = 0.001")):
        assert old in text
        text = text.replace(old, new)
    path.write_text(text + extra)
    return path
