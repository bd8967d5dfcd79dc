"""Whether two run directories hold the same results: every record array equal (NaNs equal), every field of each
record's __extra__ JSON equal except the solve's wall-clock times (keys ending in _s), and decisions.csv equal
but for its time columns. The check behind "a refactor keeps every record bit-identical":

    python benchmarks/compare_runs.py RUN_BEFORE RUN_AFTER     # exit 0 when identical
"""

from __future__ import annotations

import csv
import glob
import json
import sys

import numpy as np


def _untimed(extra: dict) -> dict:
    if isinstance(extra.get("solve"), dict):
        extra = dict(extra, solve={k: v for k, v in extra["solve"].items() if not k.endswith("_s")})
    return extra


def differences(old: str, new: str) -> tuple[int, list[str]]:
    """(records compared, what differs) between run directories ``old`` and ``new``."""
    out, n = [], 0
    for f in sorted(glob.glob(f"{old}/records/**/*.npz", recursive=True)):
        g = new + f[len(old):]
        a, b = np.load(f, allow_pickle=True), np.load(g, allow_pickle=True)
        if set(a.files) != set(b.files):
            out.append(f"{f}: keys {sorted(set(a.files) ^ set(b.files))}")
        for k in set(a.files) & set(b.files):
            x, y = a[k], b[k]
            if k == "__extra__":
                if _untimed(json.loads(str(x))) != _untimed(json.loads(str(y))):
                    out.append(f"{f}: __extra__")
            elif not np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"):
                out.append(f"{f}: {k}")
        n += 1

    def rows(p):
        with open(p) as fh:
            return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in csv.DictReader(fh)]

    if rows(f"{old}/decisions.csv") != rows(f"{new}/decisions.csv"):
        out.append("decisions.csv")
    return n, out


if __name__ == "__main__":
    n, diff = differences(sys.argv[1], sys.argv[2])
    print(f"{n} records compared, {len(diff)} differences" + "".join(f"\n  {d}" for d in diff))
    sys.exit(1 if diff or n == 0 else 0)
