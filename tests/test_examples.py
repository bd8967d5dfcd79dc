"""docs/EXAMPLES.md is executable: its ```python blocks run in order in one namespace (in a scratch
directory holding a copy of studies/), and what each prints matches the ```text block that follows it
(numbers to their printed precision, everything else exactly). A python block without an output block
prints nothing.

    python tests/test_examples.py --write   # rerun the blocks, rewrite the output blocks and the figure
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "EXAMPLES.md"
FIGURE = ("runs/example/offered_greedy_vs_round_robin.png", ROOT / "docs" / "figures" /
          "example_offered_greedy_vs_round_robin.png")
BLOCK = re.compile(r"```(python|text)\n(.*?)```\n", re.S)
NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def blocks(text: str) -> list[dict]:
    """[{code, output (or None), span of the output block or where it goes}] of the python blocks."""
    out = []
    found = list(BLOCK.finditer(text))
    for i, m in enumerate(found):
        if m.group(1) != "python":
            continue
        nxt = found[i + 1] if i + 1 < len(found) else None
        follows = nxt is not None and nxt.group(1) == "text" and not text[m.end():nxt.start()].strip()
        out.append({"code": m.group(2), "output": nxt.group(2) if follows else None,
                    "span": (nxt.start(), nxt.end()) if follows else (m.end(), m.end())})
    return out


def run_blocks(text: str, workdir: Path) -> list[str]:
    """What each python block prints, run in order in one namespace with ``workdir`` as the directory."""
    shutil.copytree(ROOT / "studies", workdir / "studies")
    ns: dict = {"__name__": "__example__"}
    printed = []
    old = os.getcwd()
    os.chdir(workdir)
    try:
        for i, b in enumerate(blocks(text)):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                exec(compile(b["code"], f"{DOC.name} python block {i + 1}", "exec"), ns)
            printed.append(buf.getvalue())
    finally:
        os.chdir(old)
    return printed


def _same_token(got: str, want: str) -> bool:
    if got == want:
        return True
    mg, mw = NUMBER.fullmatch(got), NUMBER.fullmatch(want)
    if not (mg and mw):
        return False
    frac = mw.group(1).split(".")[1] if "." in mw.group(1) else ""
    exp = int(mw.group(2)[1:]) if mw.group(2) else 0
    tol = 0.5 * 10.0 ** (exp - len(frac))  # half a unit of the last printed digit
    return abs(float(got) - float(want)) <= tol * (1 + 1e-9)


def mismatches(got: str, want: str) -> list[str]:
    """Lines that differ beyond the printed precision of their numbers."""
    g, w = got.rstrip("\n").split("\n"), want.rstrip("\n").split("\n")
    bad = [] if len(g) == len(w) else [f"{len(g)} lines printed, {len(w)} documented"]
    for lg, lw in zip(g, w):
        tg, tw = lg.split(), lw.split()
        if len(tg) != len(tw) or not all(_same_token(a, b) for a, b in zip(tg, tw)):
            bad.append(f"printed {lg!r}\n documented {lw!r}")
    return bad


def test_examples_run_and_print_what_they_document(tmp_path):
    import pytest

    pytest.importorskip("pandas")
    pytest.importorskip("matplotlib")
    text = DOC.read_text()
    bs = blocks(text)
    assert len(bs) >= 5 and sum(b["output"] is not None for b in bs) >= 4
    printed = run_blocks(text, tmp_path)
    for i, (b, got) in enumerate(zip(bs, printed)):
        if b["output"] is None:
            assert got == "", f"python block {i + 1} prints but documents no output:\n{got}"
        else:
            bad = mismatches(got, b["output"])
            assert not bad, f"python block {i + 1}:\n" + "\n".join(bad)
    assert (tmp_path / FIGURE[0]).stat().st_size > 10_000  # the figure was drawn
    assert FIGURE[1].exists()  # and the copy the document shows is in the repository


def test_number_tolerance():
    assert _same_token("5.350924", "5.35092") and not _same_token("5.35098", "5.35092")
    assert _same_token("14370", "14370") and not _same_token("14371", "14370")
    assert _same_token("1.2e-05", "1.2e-05") and not _same_token("abc", "abd")
    assert mismatches("a 1.004\n", "a 1.00\n") == [] and mismatches("a 1.01\n", "a 1.00\n")
    assert mismatches("a 1\nb\n", "a 1\n")


def write() -> None:
    """Rerun the blocks; rewrite the output blocks of the ones that print, copy the figure."""
    text = DOC.read_text()
    with tempfile.TemporaryDirectory() as d:
        printed = run_blocks(text, Path(d))
        shutil.copyfile(Path(d) / FIGURE[0], FIGURE[1])
    for b, got in sorted(zip(blocks(text), printed), key=lambda x: -x[0]["span"][0]):
        lo, hi = b["span"]
        new = f"```text\n{got}```\n" if got else ""
        if b["output"] is None and got:
            new = "\n" + new
        text = text[:lo] + new + text[hi:]
    DOC.write_text(text)
    print(f"wrote {DOC} and {FIGURE[1]}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write()
    else:
        sys.exit("usage: python tests/test_examples.py --write")
