"""Numba's on-disk kernel cache, kept in step with the kernels' sources.

Numba checks a cached kernel against its own file only: a kernel that calls into another module
(each solve kernel compiles in lm.py, nearest.py, the swarm kernels and dh_kernels) goes on
running its old machine code after that module changes, silently, until its own file changes.
`check` hashes the source of every module of the package that compiles kernels and, when the
hash differs from the one recorded beside the cache, deletes the package's cached kernels, so
they compile again from the sources as they are (once; a full compile is ~3.5 min of one core).
`dh_kernels` calls it at import: every kernel module imports dh_kernels before its kernels, so
this runs before numba loads any of them.

Where the package's `__pycache__` directories cannot be written (a read-only install), numba
caches elsewhere (NUMBA_CACHE_DIR) and this does nothing.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

SELF = Path(__file__)
PACKAGE = SELF.parent
STAMP = "kernel-sources.sha256"  # in PACKAGE/__pycache__
MARKER = b"from numba"  # a module that compiles kernels imports numba so


def kernel_sources(root: Path) -> dict[str, bytes]:
    """Every module under `root` that imports numba: its path relative to `root`, its source
    (each file read once: this runs at every process's start)."""
    sources = {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*.py")
               if p != SELF}  # this module names the marker but compiles nothing
    return {name: text for name, text in sorted(sources.items()) if MARKER in text}


def digest(root: Path) -> str:
    """One hash over the kernel modules' paths and their sources."""
    h = hashlib.sha256()
    for name, text in kernel_sources(root).items():
        h.update(name.encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def check(root: Path = PACKAGE) -> bool:
    """Delete the cached kernels under `root` if the kernel sources changed since they were
    recorded; True when it did (or there was no record yet)."""
    stamp = root / "__pycache__" / STAMP
    now = digest(root)
    try:
        if stamp.read_text() == now:
            return False
    except OSError:
        pass  # no record yet
    try:
        for cached in [*root.rglob("__pycache__/*.nbi"), *root.rglob("__pycache__/*.nbc")]:
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        partial = stamp.with_name(f"{STAMP}.{os.getpid()}")
        partial.write_text(now)
        partial.replace(stamp)  # atomic: a process starting beside this one reads one or the other
    except OSError:
        return False  # not writable here: numba keeps its cache elsewhere
    return True
