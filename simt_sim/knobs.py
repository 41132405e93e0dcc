"""The packed launch configuration the jitted engine reads: indices into `icfg` (int64) and
`fcfg` (float64, times already converted to core cycles). device.py fills them from a GPUConfig;
engine.py and memory.py read them. One list per array, so a new knob is one name here and one
line in device.py."""
from __future__ import annotations

from .state import N_LEVELS

_IC = """N_SM MAX_WARPS N_SCHED BLOCKS_PER_SM WARPS_PER_BLOCK THREADS_PER_BLOCK N_BLOCKS POLICY TWO_LEVEL_ACTIVE
DUAL_ISSUE TIMING MAX_CYCLES NO_PROGRESS STACK_DEPTH REPLAYS L1_LINE L2_LINE
DRAM_INTERLEAVE SECTOR MEM_BYTES LOCAL_BASE LOCAL_WORDS SHARED_WORDS SHARED_BANKS NULL_GUARD N_GLOBAL_WARPS
SAMPLE_INTERVAL CHECK_ALLOC JITTER_CYCLES PAUSE_STEPS TAG_SHIFT""".split()
for _i, _n in enumerate(_IC):
    globals()["IC_" + _n] = _i
# per memory space (global, local, shared, ro): the per-SM cache level its loads go through, -1: none
IC_FRONT_GLOBAL = len(_IC)
# per cache level: line bytes
IC_LEVEL_LINE = IC_FRONT_GLOBAL + 4
N_ICFG = IC_LEVEL_LINE + N_LEVELS

_FC = """LAT_ALU LAT_MUL LAT_SFU LAT_CTRL LAT_MEM_FUNCTIONAL II_ALU II_SFU II_LDST II_CTRL SHARED_LAT
L2_HIT L2_SERVICE DRAM_LAT DRAM_BPC ATOM_SERVICE SHARED_ATOM BAR_LAT ISSUE_INTERVAL TAG_CYCLES TAG_SPACING
LAT_TAKEN LAT_DIVERGE LAT_CONST DATA_CYCLES VEC_LAT GROUP_LAT DATA_PIPELINED BANK_CONFLICTS TAG_SMALL_LPC
TAG_LPC TAG_REQUEST SCHED_LOAD_LAT SCHED_LOAD_FREE SCHED_LOAD_MAX BRANCH_DELAY LAT_SYNC""".split()
for _i, _n in enumerate(_FC):
    globals()["FC_" + _n] = _i
# per cache level: hit latency (core cycles)
FC_LEVEL_HIT = len(_FC)
N_FCFG = FC_LEVEL_HIT + N_LEVELS

POLICY_LRR, POLICY_GTO, POLICY_TWO_LEVEL = 0, 1, 2  # the order of config.POLICIES

from . import isa as _isa  # noqa: E402

# the initiation intervals are indexed by functional unit
assert [FC_II_ALU + u for u in (_isa.UNIT_ALU, _isa.UNIT_SFU, _isa.UNIT_LDST, _isa.UNIT_CTRL)] == \
    [FC_II_ALU, FC_II_SFU, FC_II_LDST, FC_II_CTRL]  # noqa: F821
