"""What random access with the radio changes (issue 30 item 3): the reference study's control-plane KPIs per
[access] variant (preamble detection at its SNR, Msg2/Msg4 at the downlink SINR, contention-free handover).

    python benchmarks/access_radio.py [--snapshots 6] [--out /tmp/access_radio]   # about 2 min here

Prints the Markdown table of docs/MODEL.md ("Random access with the radio").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _variants import run_variant  # noqa: E402

ALWAYS = {"preamble_detection": "always", "message_decoding": "always", "handover_access": "contention"}
VARIANTS = [  # every key given: the defaults (detection and decoding with the radio) do not leak into a row
    ("collisions only (before)", ALWAYS),
    ("+ preamble detection at its SNR", {**ALWAYS, "preamble_detection": "snr"}),
    ("+ Msg2/Msg4 at the downlink SINR (the defaults)", {**ALWAYS, "preamble_detection": "snr",
                                                         "message_decoding": "sinr"}),
    ("+ contention-free handover", {"preamble_detection": "snr", "message_decoding": "sinr",
                                    "handover_access": "contention_free"}),
    ("contention-free handover alone", {**ALWAYS, "handover_access": "contention_free"}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshots", type=int, default=6)
    ap.add_argument("--out", default="/tmp/access_radio")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, (label, keys) in enumerate(VARIANTS):
        _, kpi, wall = run_variant(out, i, "access", keys, snapshots=args.snapshots)
        rows.append((label, kpi, wall))
        print(label, f"{rows[-1][2]:.0f} s", file=sys.stderr)
    print(f"Reference study, both scenarios, {args.snapshots} snapshots after the warm-up "
          f"(`python benchmarks/access_radio.py --snapshots {args.snapshots}`); means over cells and snapshots:\n")
    head = "| variant |"
    for sc in ("ue100", "ue300"):
        for cp in ("nearest", "ssb_plan_nearest"):
            head += f" {sc} / {cp}: access success, handover failure |"
    print(head)
    print("|---|" + "---|" * 4)
    for label, kpi, _ in rows:
        line = f"| {label} |"
        for sc in ("ue100", "ue300"):
            for cp in ("nearest", "ssb_plan_nearest"):
                a = kpi.get((sc, cp, "access_success_probability"), {}).get("mean", "nan")
                h = kpi.get((sc, cp, "handover_failure_rate"), {}).get("mean", "nan")
                line += f" {float(a):.4f}, {float(h):.3f} |"
        print(line)


if __name__ == "__main__":
    main()
