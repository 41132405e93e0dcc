"""simt-sim: a cycle-level SIMT GPU simulator (numba) for GPU ray-traversal programs.

On import, a guard keeps numba's on-disk cache of the engine honest: numba keys a cached
function on its own source file only, so a cycle loop cached before an edit of memory.py, bits.py, isa.py,
knobs.py, state.py or jit.py would keep the old code inlined into it. The guard hashes those
sources and drops the package's cached machine code when the hash changes.

`__version__` is the package version (pyproject.toml reads it from here); experiment records
store it beside the git commit.
"""
from __future__ import annotations

__version__ = "0.1.0"

import hashlib
import os
from pathlib import Path

_ENGINE_SOURCES = ("engine.py", "memory.py", "bits.py", "state.py", "knobs.py", "isa.py", "jit.py")


def _guard_numba_cache() -> None:
    here = Path(__file__).resolve().parent
    cache = here / "__pycache__"
    try:
        digest = hashlib.sha256(b"".join((here / f).read_bytes() for f in _ENGINE_SOURCES)).hexdigest()
        stamp = cache / "engine_sources.sha256"
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(exist_ok=True)
        for f in cache.iterdir():
            if f.suffix in (".nbi", ".nbc"):
                try:
                    f.unlink()
                except OSError:
                    pass
        tmp = cache / f".engine_sources.{os.getpid()}.tmp"
        tmp.write_text(digest + "\n")
        os.replace(tmp, stamp)
    except OSError:  # read-only install: numba then caches elsewhere or not at all
        pass


_guard_numba_cache()
