"""How the engine's units are compiled. Every jitted function of the engine and the memory
system is nopython, cached on disk (cache=True) and compiled *without numba's reference-counting
runtime* (_nrt=False): the engine allocates nothing, device.py owns every array for the duration
of a launch, so the incref/decref calls numba would otherwise place around every array it passes
or takes from a record (thousands of call sites in the cycle loop, measured: they cost more than
the simulation) are not emitted at all.

`unit` compiles a unit as a function of its own (called: memory levels, once per transaction);
`inline_unit` inlines it into its caller at numba-IR level (the hot units of the cycle loop).
With SIMT_SIM_NOINLINE=1 in the environment inline units stay functions of their own, so that a
profiler can name them (experiments/profile_engine.py; about 2x slower: use a separate
NUMBA_CACHE_DIR, as that script does, because numba's cache does not key on this switch).
"""
from __future__ import annotations

import os

from numba import njit

unit = njit(cache=True, _nrt=False)
inline_unit = unit if os.environ.get("SIMT_SIM_NOINLINE") == "1" else njit(cache=True, _nrt=False, inline="always")
