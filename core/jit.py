"""Compiled kernels: numba's njit with an on-disk cache that is safe across modules.

numba keys a cached function on its own source file only, so a kernel that calls a kernel from
another module would keep running the callee's old code after an edit. All kernels share one cache
folder named by a hash of every source file of the core, the simulator and the model stage, so any edit
starts afresh.
Compiling everything takes a few seconds; cached, a new process starts in well under a second.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numba
from numba import njit


def _cache_dir() -> str | None:
    """A writable folder for this exact version of the sources, or None to compile in memory."""
    digest = hashlib.sha256()
    package = Path(__file__).resolve().parent.parent
    for path in sorted([*package.glob("core/*.py"), *package.glob("sim/*.py"), *package.glob("models/*.py")]):
        digest.update(f"{path.parent.name}/{path.name}".encode())
        digest.update(path.read_bytes())
    tag = f"numba-{numba.__version__}-{digest.hexdigest()[:16]}"
    bases = [os.environ.get("QUADFDI_CACHE_DIR"), os.environ.get("XDG_CACHE_HOME"),
             os.path.join(os.path.expanduser("~"), ".cache"),
             os.path.join(tempfile.gettempdir(), f"quadfdi-{os.getuid()}")]
    for base in filter(None, bases):
        folder = os.path.join(base, "quadfdi", tag) if base != bases[0] else os.path.join(base, tag)
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    return None


_CACHE = _cache_dir()
if _CACHE is not None:
    numba.config.CACHE_DIR = _CACHE


def kernel(fn: Callable) -> Callable:
    """Compile `fn` in nopython mode, cached on disk where a cache folder could be made."""
    return njit(cache=_CACHE is not None)(fn)
