"""Bit operations on 32-lane masks, shared by the engine's units and the memory system."""
from __future__ import annotations

import numpy as np

from .jit import inline_unit


@inline_unit
def popcount32(x):
    """Number of set bits of the low 32 bits of x (branch-free)."""
    v = np.int64(x) & 0xFFFFFFFF
    v = v - ((v >> 1) & 0x55555555)
    v = (v & 0x33333333) + ((v >> 2) & 0x33333333)
    v = (v + (v >> 4)) & 0x0F0F0F0F
    return ((v * 0x01010101) & 0xFFFFFFFF) >> 24
