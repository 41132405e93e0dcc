"""Device: device memory (malloc/upload/download) and kernel launches that share it.

Memory is one flat uint32 array with a float32 view. Addresses are byte addresses; the first
256 bytes are never allocated, so a null pointer faults. Local memory (per-thread arrays) is
placed above the heap at each launch, interleaved by lane as CUDA does. L2 contents persist
across launches (as on hardware); L1 and read-only caches are invalidated at each launch
(Fermi/Kepler L1s are not coherent, the driver flushes them at kernel boundaries).
"""
from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from . import engine as E
from . import isa
from . import knobs as K
from . import memory as M
from . import state as S
from .config import GPUConfig, POLICIES
from .program import Program
from .stats import KernelStats

NULL_GUARD = 256
ALIGN = 256
MAX_GRID = 2 ** 31 - 1  # blocks per launch: CUDA's gridDim.x limit (compute capability >= 3.0)
# Launches of more threads than this are announced with a time estimate: the simulator runs
# about 3e7 thread instructions per second on one core (`simt-sim bench`, docs/architecture.md).
LONG_LAUNCH_THREADS = 2 ** 26
THREAD_INSTS_PER_S = 3e7


class SimulationError(RuntimeError):
    """A launch stopped: memory fault, stack overflow, hang (watchdog)."""


class LaunchError(ValueError):
    """A launch that cannot start: bad dimensions, arguments, resources."""


class LongLaunchWarning(UserWarning):
    """A launch large enough to run for minutes or hours."""


ERROR_TEXT = {
    E.E_ADDR_RANGE: "address out of range",
    E.E_MISALIGNED: "misaligned address",
    E.E_STACK_OVERFLOW: "SIMT reconvergence stack overflow",
    E.E_MAX_CYCLES: "watchdog: max_cycles exceeded",
    E.E_DEADLOCK: "hang: no warp can ever issue again (deadlock)",
    E.E_PC_RANGE: "pc out of range",
    E.E_SHARED_RANGE: "shared memory address out of range",
    E.E_LOCAL_RANGE: "local memory address out of range",
    E.E_NO_PROGRESS: "watchdog: no instruction issued for no_progress_cycles",
    E.E_BRK_NO_LOOP: "brk/cont without an enclosing loop entry",
    E.E_ALLOC_RANGE: "address outside every allocation (memcheck)",
    E.E_BAD_OPCODE: "unknown opcode",
    E.E_WALL_CLOCK: "watchdog: wall-clock budget exceeded",
}
WAIT_TEXT = {E.W_FREE: "finished", E.W_ACTIVE: "ready/scoreboard", E.W_BARRIER: "barrier"}


class Device:
    def __init__(self, config: GPUConfig, timing: bool = True, initial_bytes: int = 1 << 20,
                 state_sample_interval: int = 16, check_allocations: bool = True,
                 memory_jitter_seed: int | None = None, memory_jitter_cycles: int = 256,
                 wall_clock_budget_s: float | None = None, pause_visits: int = 1 << 18):
        """state_sample_interval: warp states (stall reasons) are sampled every this many cycles
        per scheduler, on a grid (a stalled scheduler is woken for its sample), like ncu's warp-state
        sampling; 1 samples at every visit (slower, closest to per-cycle counting).
        check_allocations: every global/read-only access must lie inside one allocation (like
        compute-sanitizer's memcheck; off: only the heap bounds are checked).
        memory_jitter_seed: timing mode only; each memory instruction's completion gets a seeded
        pseudo-random extra delay in [0, memory_jitter_cycles) (for tests: architectural results
        must not depend on memory timing).
        wall_clock_budget_s: a launch that runs longer stops with the watchdog's warp dump.
        pause_visits: the jitted loop returns to Python after this many scheduler visits (so
        Ctrl-C and the wall-clock budget act within a fraction of a second), then resumes."""
        if not isinstance(state_sample_interval, (int, np.integer)) or state_sample_interval < 1:
            raise ValueError("state_sample_interval must be an integer >= 1")
        if memory_jitter_seed is not None and (not isinstance(memory_jitter_seed, (int, np.integer))
                                               or memory_jitter_seed < 0):
            raise ValueError(f"memory_jitter_seed must be a non-negative integer or None, got {memory_jitter_seed!r}")
        if not isinstance(memory_jitter_cycles, (int, np.integer)) or memory_jitter_cycles < 1:
            raise ValueError(f"memory_jitter_cycles must be an integer >= 1, got {memory_jitter_cycles!r}")
        if wall_clock_budget_s is not None and not wall_clock_budget_s > 0:
            raise ValueError(f"wall_clock_budget_s must be positive or None, got {wall_clock_budget_s!r}")
        if not isinstance(pause_visits, (int, np.integer)) or pause_visits < 1:
            raise ValueError(f"pause_visits must be an integer >= 1, got {pause_visits!r}")
        self.config = config
        self.timing = timing
        self.state_sample_interval = int(state_sample_interval)
        self.check_allocations = bool(check_allocations)
        self.memory_jitter_seed = memory_jitter_seed
        self.memory_jitter_cycles = int(memory_jitter_cycles)
        self.wall_clock_budget_s = wall_clock_budget_s
        self.pause_visits = int(pause_visits)
        self._mem = np.zeros(max(initial_bytes, 4096) // 4, np.uint32)
        self._heap_end = NULL_GUARD
        self.allocations: list[tuple[int, int]] = []
        c = config
        self._l2 = S.new_cache(c.l2_banks, c.l2_bytes // (c.l2_line * c.l2_ways * c.l2_banks), c.l2_ways)
        self.launches: list[KernelStats] = []

    # -- memory -------------------------------------------------------------------------------------------
    @property
    def mem_u32(self) -> np.ndarray:
        return self._mem

    def _ensure(self, n_bytes: int) -> None:
        if n_bytes > self._mem.nbytes:
            new = np.zeros(max(n_bytes, 2 * self._mem.nbytes) // 4 + 1, np.uint32)
            new[:len(self._mem)] = self._mem
            self._mem = new

    def malloc(self, n_bytes: int) -> int:
        if n_bytes <= 0:
            raise ValueError(f"malloc of {n_bytes} bytes")
        addr = -(-self._heap_end // ALIGN) * ALIGN
        self._heap_end = addr + n_bytes
        self._ensure(self._heap_end)
        self._mem[addr // 4: -(-self._heap_end // 4)] = 0  # fresh memory reads as zero (local memory of
        self.allocations.append((addr, n_bytes))           # earlier launches lives above the heap)
        return addr

    def upload(self, array: np.ndarray) -> int:
        """Copy a numpy array (any 4-byte-multiple dtype) into fresh device memory; returns its address."""
        data = np.ascontiguousarray(array)
        if data.nbytes % 4:
            raise ValueError("upload: array size must be a multiple of 4 bytes")
        addr = self.malloc(max(data.nbytes, 4))
        self.write(addr, data)
        return addr

    def write(self, addr: int, array: np.ndarray) -> None:
        words = np.ascontiguousarray(array).view(np.uint32).ravel()
        self._check_range(addr, words.nbytes)
        self._mem[addr // 4: addr // 4 + len(words)] = words

    def download(self, addr: int, count: int, dtype=np.uint32) -> np.ndarray:
        dtype = np.dtype(dtype)
        n_bytes = count * dtype.itemsize
        self._check_range(addr, n_bytes)
        return self._mem[addr // 4: addr // 4 + -(-n_bytes // 4)].view(np.uint8)[:n_bytes].view(dtype).copy()

    def _check_range(self, addr: int, n_bytes: int) -> None:
        if addr % 4 or addr < NULL_GUARD or addr + n_bytes > self._heap_end:
            raise ValueError(f"device range [{addr}, {addr + n_bytes}) is not inside allocated memory")

    # -- launch -----------------------------------------------------------------------------------------------
    def launch(self, program: Program, grid: int, block: int, args=None, max_cycles: int | None = None,
               keep_per_warp: bool = False) -> KernelStats:
        cfg = self.config
        if not isinstance(grid, (int, np.integer)) or grid < 1:
            raise LaunchError(f"{program.name}: grid must be a positive integer, got {grid!r}")
        if grid > MAX_GRID:
            raise LaunchError(f"{program.name}: a grid of {grid} blocks exceeds CUDA's limit of 2^31 - 1 blocks "
                              f"(gridDim.x since compute capability 3.0)")
        if not isinstance(block, (int, np.integer)) or block < 1 or block > cfg.max_threads_per_block:
            raise LaunchError(f"{program.name}: block must be 1..{cfg.max_threads_per_block} threads, got {block!r}")
        if grid * block > LONG_LAUNCH_THREADS:
            warnings.warn(f"{program.name}: {grid * block:,} threads; at about {THREAD_INSTS_PER_S:.0e} simulated "
                          f"thread instructions per second this launch takes about "
                          f"{grid * block / THREAD_INSTS_PER_S / 60:.1f} min per instruction each thread executes",
                          LongLaunchWarning, stacklevel=2)
        params = self._pack_params(program, args)
        try:
            occ = cfg.occupancy(int(block), program.n_regs, program.shared_bytes)
        except ValueError as e:
            raise LaunchError(f"{program.name}: {e}") from None
        bps, wpb = occ["blocks_per_sm"], occ["warps_per_block"]
        n_sm, W, NS = cfg.n_sm, cfg.max_warps_per_sm, cfg.n_schedulers
        n_slots = n_sm * W
        local_words = program.local_bytes // 4
        local_base = -(-self._heap_end // ALIGN) * ALIGN
        local_bytes_total = n_slots * local_words * 32 * 4
        self._ensure(local_base + local_bytes_total + 4)
        mem_bytes = local_base + local_bytes_total
        shared_words = -(-program.shared_bytes // 4)
        n_regions = len(program.regions)

        timing = self.timing
        icfg = np.zeros(K.N_ICFG, np.int64)
        icfg[K.IC_N_SM], icfg[K.IC_MAX_WARPS], icfg[K.IC_N_SCHED] = n_sm, W, NS
        icfg[K.IC_BLOCKS_PER_SM], icfg[K.IC_WARPS_PER_BLOCK] = bps, wpb
        icfg[K.IC_THREADS_PER_BLOCK], icfg[K.IC_N_BLOCKS] = block, grid
        icfg[K.IC_POLICY] = POLICIES.index(cfg.policy) if timing else K.POLICY_GTO
        icfg[K.IC_TWO_LEVEL_ACTIVE] = cfg.two_level_active
        icfg[K.IC_DUAL_ISSUE] = int(cfg.dual_issue and timing)
        icfg[K.IC_TIMING] = int(timing)
        icfg[K.IC_MAX_CYCLES] = max_cycles if max_cycles is not None else cfg.max_cycles
        icfg[K.IC_NO_PROGRESS] = cfg.no_progress_cycles
        icfg[K.IC_STACK_DEPTH] = cfg.simt_stack_depth
        icfg[K.IC_REPLAYS] = int(cfg.replays and timing)
        icfg[K.IC_L1_LINE] = cfg.l1_line  # the coalescing line of loads that bypass the per-SM levels
        icfg[K.IC_L2_LINE], icfg[K.IC_DRAM_INTERLEAVE], icfg[K.IC_SECTOR] = cfg.l2_line, cfg.dram_interleave, cfg.sector_bytes
        icfg[K.IC_MEM_BYTES], icfg[K.IC_LOCAL_BASE], icfg[K.IC_LOCAL_WORDS] = mem_bytes, local_base, local_words
        icfg[K.IC_SHARED_WORDS], icfg[K.IC_SHARED_BANKS], icfg[K.IC_NULL_GUARD] = shared_words, cfg.shared_banks, NULL_GUARD
        icfg[K.IC_N_GLOBAL_WARPS] = grid * wpb
        icfg[K.IC_SAMPLE_INTERVAL] = self.state_sample_interval
        icfg[K.IC_CHECK_ALLOC] = int(self.check_allocations)
        icfg[K.IC_JITTER_CYCLES] = self.memory_jitter_cycles if (timing and self.memory_jitter_seed is not None) else 0
        icfg[K.IC_PAUSE_STEPS] = self.pause_visits
        icfg[K.IC_TAG_SHIFT] = cfg.l1_tag_line_bytes.bit_length() - 1  # byte address -> L1 tag line (a power of two)
        # the memory hierarchy as data: which per-SM level each space's loads use, and each level's line
        front = {isa.SPACE_GLOBAL: S.LEVEL_L1 if cfg.l1_caches_global else -1,
                 isa.SPACE_LOCAL: S.LEVEL_L1 if cfg.l1_caches_local else -1,
                 isa.SPACE_SHARED: -1,
                 isa.SPACE_RO: S.LEVEL_RO if cfg.ro_enabled else -1}
        for space, level in front.items():
            icfg[K.IC_FRONT_GLOBAL + space] = level if timing else -1
        icfg[K.IC_LEVEL_LINE + S.LEVEL_L1] = cfg.l1_line
        icfg[K.IC_LEVEL_LINE + S.LEVEL_RO] = cfg.l1_line if cfg.ro_via_l1 else cfg.ro_line
        icfg[K.IC_LEVEL_LINE + S.LEVEL_L2] = cfg.l2_line

        der = cfg.derived()
        fcfg = np.zeros(K.N_FCFG, np.float64)
        if timing:
            fcfg[K.FC_LAT_ALU], fcfg[K.FC_LAT_MUL], fcfg[K.FC_LAT_SFU] = cfg.alu_latency, cfg.mul_latency, cfg.sfu_latency
            fcfg[K.FC_LAT_CTRL] = cfg.branch_latency
            fcfg[K.FC_LAT_TAKEN] = cfg.taken_branch_latency or cfg.branch_latency
            fcfg[K.FC_LAT_DIVERGE] = cfg.divergent_branch_latency or cfg.branch_latency
            fcfg[K.FC_LAT_CONST] = cfg.const_latency or cfg.alu_latency
            fcfg[K.FC_BRANCH_DELAY] = cfg.branch_issue_delay
            fcfg[K.FC_LAT_SYNC] = cfg.warpsync_latency
            fcfg[K.FC_II_ALU] = 32.0 / cfg.alu_lanes_per_scheduler
            fcfg[K.FC_II_SFU] = 32.0 / cfg.sfu_lanes_per_scheduler
            fcfg[K.FC_II_LDST] = 32.0 / cfg.ldst_lanes_per_scheduler
            fcfg[K.FC_II_CTRL] = cfg.branch_ii
            fcfg[K.FC_SHARED_LAT] = cfg.shared_latency
            fcfg[K.FC_L2_HIT], fcfg[K.FC_L2_SERVICE] = der["l2_hit"], der["l2_cycles_per_byte"]
            fcfg[K.FC_ISSUE_INTERVAL] = cfg.issue_interval
            fcfg[K.FC_DRAM_LAT] = der["dram_latency"]
            fcfg[K.FC_DRAM_BPC] = der["dram_bytes_per_core_cycle_per_channel"]
            fcfg[K.FC_ATOM_SERVICE] = der["l2_atomic"]
            fcfg[K.FC_SHARED_ATOM] = cfg.shared_atomic_cycles
            fcfg[K.FC_BAR_LAT] = cfg.barrier_latency
            fcfg[K.FC_LAT_MEM_FUNCTIONAL] = 1.0
            fcfg[K.FC_TAG_CYCLES], fcfg[K.FC_TAG_SPACING] = cfg.l1_tag_cycles_per_line, cfg.l1_tag_line_spacing
            fcfg[K.FC_DATA_CYCLES], fcfg[K.FC_VEC_LAT] = cfg.l1_load_cycles_per_word, cfg.l1_vector_load_latency
            fcfg[K.FC_GROUP_LAT] = cfg.l1_load_group_latency
            fcfg[K.FC_DATA_PIPELINED] = 1.0 if cfg.l1_data_stage_pipelined else 0.0
            fcfg[K.FC_BANK_CONFLICTS] = 1.0 if cfg.l1_bank_conflicts else 0.0
            fcfg[K.FC_TAG_SMALL_LPC], fcfg[K.FC_TAG_LPC] = cfg.l1_tag_small_lines_per_cycle, cfg.l1_tag_lines_per_cycle
            fcfg[K.FC_TAG_REQUEST] = cfg.l1_tag_request_cycles
            fcfg[K.FC_SCHED_LOAD_LAT], fcfg[K.FC_SCHED_LOAD_FREE] = cfg.l1_sched_load_latency, cfg.l1_sched_load_free
            fcfg[K.FC_SCHED_LOAD_MAX] = cfg.l1_sched_load_max
            fcfg[K.FC_LEVEL_HIT + S.LEVEL_L1] = cfg.l1_hit_latency
            fcfg[K.FC_LEVEL_HIT + S.LEVEL_RO] = cfg.l1_hit_latency if cfg.ro_via_l1 else cfg.ro_hit_latency
            fcfg[K.FC_LEVEL_HIT + S.LEVEL_L2] = der["l2_hit"]
        else:
            # functional-only: every instruction completes in one cycle, no hierarchy
            for i in (K.FC_LAT_ALU, K.FC_LAT_MUL, K.FC_LAT_SFU, K.FC_LAT_CTRL, K.FC_LAT_MEM_FUNCTIONAL, K.FC_BAR_LAT,
                      K.FC_LAT_TAKEN, K.FC_LAT_DIVERGE, K.FC_LAT_CONST, K.FC_LAT_SYNC):
                fcfg[i] = 1.0
            fcfg[K.FC_DRAM_BPC] = 1.0

        code = program.code
        prog = S.Prog(code, program.dep_regs, program.dep_preds, program.op_unit, program.op_latency,
                      program.op_kind, program.can_miss, program.pc_region, params)
        regs_u = np.zeros((n_slots, program.n_regs, 32), np.uint32)
        D = cfg.simt_stack_depth
        # Layout for the cache: an issue touches one warp's scalars, its top stack entry and the
        # scoreboard of its operands; in a full H100 (8448 warp slots, tens of MB of state) each of
        # those is a cache miss, so the fields an issue reads together share cache lines. The
        # scalar fields are the columns of one (n_slots, 8) array (one 64-B line per warp), a stack
        # entry's pc / reconvergence pc / mask are one 24-B record, and each register's and
        # predicate's ready time sits beside the others of its warp.
        scal = np.zeros((n_slots, 8), np.int64)
        stack = np.zeros((n_slots, D, 3), np.int64)
        # (n_slots, D, 6): [..., 4] is the low word of field 2 on a little-endian host
        assert sys.byteorder == "little", "the packed SIMT stack assumes a little-endian host"
        stack_u32 = stack.view(np.uint32)
        warps = S.Warps(regs_u, regs_u.view(np.float32), np.zeros((n_slots, program.n_preds), np.uint32),
                        np.zeros((n_slots, program.n_regs), np.int64), np.zeros((n_slots, program.n_regs), np.uint8),
                        np.zeros((n_slots, program.n_preds), np.int64), stack[:, :, 0],
                        stack[:, :, 1], stack_u32[:, :, 4],
                        scal[:, 0], scal[:, 1], scal[:, 2], scal[:, 3], scal[:, 4], scal[:, 5], scal[:, 6],
                        scal[:, 7])
        n_bslots = n_sm * bps
        blocks = S.Blocks(*(np.zeros(n_bslots, np.int64) for _ in range(4)))
        n_q = n_sm * NS
        sch = S.Scheds(np.zeros((n_sm, NS), np.int64), np.full((n_sm, NS), -1, np.int64),
                       np.zeros((n_sm, NS, 4), np.float64), np.zeros((n_q, n_regions, E.N_WARP_STATES), np.int64),
                       np.zeros(n_q, np.int64), np.zeros(n_q, np.int64), np.zeros(n_q, np.int64),
                       np.full(n_q, -1, np.int64), np.zeros(n_q, np.int64), np.zeros((n_sm, NS), np.int64),
                       np.zeros(n_sm, np.int64), np.zeros(n_sm, np.int64),
                       np.zeros((n_q, max(1, W // NS)), np.int64), np.zeros(n_q, np.int64),
                       np.full((n_q, max(1, W // NS)), E.INF_CYCLE, np.int64), np.zeros((n_q, max(1, W // NS)), np.int64))
        if timing:
            l1 = S.new_cache(n_sm, cfg.l1_bytes // (cfg.l1_line * cfg.l1_ways), cfg.l1_ways)
            ro = l1 if cfg.ro_via_l1 else S.new_cache(n_sm, cfg.ro_bytes // (cfg.ro_line * cfg.ro_ways), cfg.ro_ways)
            l2 = self._l2
            l2_bank_free = np.zeros(cfg.l2_banks, np.float64)
            dram_free = np.zeros(cfg.dram_channels, np.float64)
            mshr = np.zeros((n_sm, cfg.mshrs_per_sm), np.float64)
        else:
            l1 = ro = l2 = S.new_cache(1, 1, 1)
            l2_bank_free = np.zeros(1, np.float64)
            dram_free = np.zeros(1, np.float64)
            mshr = np.zeros((n_sm, 1), np.float64)
        starts = np.array([a for a, _ in self.allocations] or [0], np.int64)
        ends = np.array([a + n for a, n in self.allocations] or [0], np.int64)
        order = np.argsort(starts, kind="stable")
        seed = 0 if self.memory_jitter_seed is None else int(self.memory_jitter_seed)
        rng = np.array([(seed * 0x9E3779B97F4A7C15 + 0x2545F4914F6CDD1D) & 0xFFFFFFFFFFFFFFFF or 1], np.uint64)
        ms = S.MemSys(self._mem, np.zeros(max(1, n_sm * bps * shared_words), np.uint32), (l1, ro, l2), l2_bank_free,
                      dram_free, mshr, np.zeros(n_sm, np.float64), np.zeros(n_sm, np.float64),
                      np.zeros((n_sm * cfg.n_schedulers, M.SCHED_LOAD_SLOTS), np.float64), starts[order], ends[order], rng)
        ctrs = S.Counters(np.zeros((n_regions, E.N_COUNTERS), np.int64), np.zeros((n_regions, 33), np.int64),
                          np.zeros((n_regions, E.N_WARP_STATES), np.int64), np.zeros(E.N_SCHED_STATES, np.int64),
                          np.zeros(M.N_MEM_COUNTERS, np.int64), np.zeros(M.N_MEM_FCOUNTERS, np.float64),
                          np.zeros(E.N_GCTR, np.int64), np.zeros((grid * wpb if keep_per_warp else 0, 2), np.int64),
                          np.zeros((len(code), 3), np.int64), np.zeros(8, np.int64), np.zeros(S.N_LOOP, np.int64),
                          np.zeros(1, np.float64))
        scr = S.new_scratch(W // NS)

        t0 = time.perf_counter()
        self._run(program, prog, icfg, fcfg, warps, blocks, sch, ms, ctrs, scr, t0)
        wall = time.perf_counter() - t0
        err = ctrs.err
        ctr, hist, stall, sched_stall = ctrs.ctr, ctrs.hist, ctrs.stall, ctrs.sched_stall
        mem_ctr, mem_fctr, gctr, warp_ctr, pc_ctr = ctrs.mem_ctr, ctrs.mem_fctr, ctrs.gctr, ctrs.warp_ctr, ctrs.pc_ctr
        if err[0] != E.E_OK:
            raise SimulationError(self._describe_error(program, err, warps.st_pc, warps.st_top, warps.st_mask,
                                                       warps.state, warps.ready, warps.wait, blocks.ctaid,
                                                       warps.block, n_slots))
        if timing:
            self._l2.ready[:] = np.minimum(self._l2.ready, 0.0)  # lines filled during this launch are ready for the next
        stats = KernelStats.from_arrays(
            kernel=program.name, gpu=cfg.name, timing=timing, grid=int(grid), block=int(block),
            cycles=int(gctr[E.G_CYCLES]), core_mhz=cfg.core_mhz, regions=program.regions, ctr=ctr, hist=hist,
            stall=stall, sched_stall=sched_stall, mem_ctr=mem_ctr, mem_fctr=mem_fctr, gctr=gctr, occupancy=occ,
            config=cfg.to_dict(), wall_s=wall, warp_ctr=warp_ctr if keep_per_warp else None, pc_ctr=pc_ctr)
        self.launches.append(stats)
        return stats

    def _run(self, program, prog, icfg, fcfg, warps, blocks, sch, ms, ctrs, scr, t0) -> None:
        """Call the jitted loop until the launch is done; between pauses Python handles signals
        (Ctrl-C raises KeyboardInterrupt here) and the wall-clock budget."""
        while True:
            status = E.simulate(prog, icfg, fcfg, warps, blocks, sch, ms, ctrs, scr)
            if status != E.RUN_PAUSED:
                return
            budget = self.wall_clock_budget_s
            if budget is not None and time.perf_counter() - t0 > budget:
                err = ctrs.err
                err[:] = [E.E_WALL_CLOCK, -1, -1, -1, 0, ctrs.loop[S.LS_CYCLE], -1, int(budget * 1000)]
                return

    def _pack_params(self, program: Program, args) -> np.ndarray:
        names = program.params
        if args is None:
            args = {}
        if isinstance(args, dict):
            missing = [n for n in names if n not in args]
            extra = [n for n in args if n not in names]
            if missing or extra:
                raise LaunchError(f"{program.name}: parameters {names}; missing {missing}, unknown {extra}")
            values = [args[n] for n in names]
        else:
            values = list(args)
            if len(values) != len(names):
                raise LaunchError(f"{program.name}: expects {len(names)} parameters {names}, got {len(values)}")
        out = np.zeros(max(1, len(values)), np.uint32)
        for i, v in enumerate(values):
            if isinstance(v, (float, np.floating)):
                out[i] = isa.f32_bits(float(v)) & 0xFFFFFFFF
            else:
                out[i] = int(v) & 0xFFFFFFFF
        return out

    def _describe_error(self, program, err, st_pc, st_top, st_mask, w_state, w_ready, w_wait, b_ctaid, w_block, n_slots):
        code, pc, g, lane, addr, cycle, block, extra = (int(x) for x in err)
        text = ERROR_TEXT.get(code, f"error {code}")
        msg = f"kernel {program.name!r}: {text} at cycle {cycle}"
        if pc >= 0:
            op = isa.BY_CODE.get(int(program.code[pc, isa.F_OP])) if pc < len(program.code) else None
            msg += f", pc {pc}" + (f" ({op.name})" if op else "")
        if g >= 0:
            msg += f", warp slot {g} (block {int(b_ctaid[w_block[g]])})"
        if lane >= 0:
            msg += f", lane {lane}"
        if code in (E.E_ADDR_RANGE, E.E_MISALIGNED, E.E_SHARED_RANGE, E.E_LOCAL_RANGE):
            msg += f", address {addr:#x}"
            msg += {E.E_MISALIGNED: f" (access of {extra} bytes)", E.E_ADDR_RANGE: f" (valid: {NULL_GUARD:#x}..{extra:#x})",
                    E.E_SHARED_RANGE: f" (block has {extra} bytes)", E.E_LOCAL_RANGE: f" (thread has {extra} bytes)"}[code]
        if code == E.E_ALLOC_RANGE:
            msg += f", address {addr:#x}"
            if 0 <= extra < len(self.allocations):
                start, size = sorted(self.allocations)[extra]
                msg += (f": {addr - start - size} bytes past the end of allocation #{extra} "
                        f"[{start:#x}, {start + size:#x}) of {size} bytes")
            else:
                msg += " (below the first allocation)"
        if code == E.E_BAD_OPCODE:
            msg += f" (opcode number {extra} has no row in the ISA table)"
        if code == E.E_STACK_OVERFLOW:
            msg += f" (depth {extra})"
        if code == E.E_WALL_CLOCK:
            msg += f" (budget {extra / 1000:g} s)"
        if code in (E.E_MAX_CYCLES, E.E_DEADLOCK, E.E_NO_PROGRESS, E.E_WALL_CLOCK):
            lines = ["warp dump (slot: block, pc, active mask, waiting on):"]
            for w in range(n_slots):
                if w_state[w] == E.W_FREE:
                    continue
                top = int(st_top[w]) - 1
                reason = WAIT_TEXT[int(w_state[w])]
                if w_state[w] == E.W_ACTIVE:
                    reason = f"ready at cycle {int(w_ready[w])}" + (" (memory)" if w_wait[w] else "")
                lines.append(f"  warp {w}: block {int(b_ctaid[w_block[w]])}, pc {int(st_pc[w, top])}, "
                             f"mask {int(st_mask[w, top]):#010x}, {reason}")
            msg += "\n" + "\n".join(lines[:65]) + ("\n  ..." if len(lines) > 65 else "")
        return msg
