"""Run directory helpers: atomic writes (temporary file, fsync, rename) and the manifest.

A reader never sees a half-written file under its final name; manifest.json says "complete": true
only after every output of the run has been written.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp creates 0600; results are for everyone to read
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def write_manifest(out_dir: str | Path, manifest: dict) -> None:
    atomic_write_text(Path(out_dir) / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def versions() -> dict[str, str]:
    """Versions of Python, the package and the numerical/solver libraries."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version()}
    for name in ("lmcsn-opt", "numpy", "scipy", "cvxpy", "clarabel", "osqp", "h3", "skyfield", "sgp4", "highspy",
                 "scs", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out
