"""Shared by the benchmarks: record a result block in docs/PERFORMANCE.md between its markers."""

from pathlib import Path


def write_block(root: Path, name: str, text: str) -> None:
    """Replace the text between <!-- BEGIN name --> and <!-- END name --> in docs/PERFORMANCE.md."""
    p = root / "docs" / "PERFORMANCE.md"
    doc = p.read_text()
    a, b = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    i, j = doc.index(a) + len(a), doc.index(b)
    p.write_text(doc[:i] + "\n" + text + "\n" + doc[j:])
