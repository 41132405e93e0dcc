"""The golden model: a small, slow, obvious, untimed interpreter of a `Program`.

It is the independent reference the engine is checked against (docs/golden_model.md). It owns
nothing the engine uses and uses nothing the engine owns: no numba, no code from engine.py or
memory.py (nor device.py's launch code). It reads only the specification: `isa.py` (field
indices, opcode rows, operand kinds, memory modifiers, special-register ids), the Program's
encoded table and metadata, and `GPUConfig` for the machine's shape (SMs, warp slots,
occupancy, stack depth), which decides where blocks run and therefore `%smid` and the
addresses of local memory.

Semantics (the engine's functional truth, written again from docs/isa.md and docs/engine.md):
32-lane warps in blocks; one IPDOM reconvergence stack of (pc, reconvergence pc, lane mask)
entries per warp; guard predicates; votes, ballots and shuffles over the executing lanes;
special registers; per-block shared memory; barriers that count warps; loads and stores of 1,
2 or 4 words to global, local (interleaved by lane in device memory, as CUDA and the engine
lay it out), shared and read-only memory; atomics applied to the lanes of one instruction in
lane order (lane 0 first), so old values are exact; float32 arithmetic with the engine's
rounding rules.

Scheduling is plain round-robin: every resident warp that is not waiting at a barrier
executes one instruction per round, in warp-slot order. There are no cycles: results of
race-free programs do not depend on the order, and `%clock` reads the number of warp
instructions executed so far (monotonic, nothing more). Blocks of the first wave go where the
engine puts them (block b on SM b % n_sm, block slot b // n_sm); a later block takes the slot
of the block that finished first in this model's order, which need not be the engine's, so
for grids larger than one wave `%smid` and the local-memory image may differ
(`GoldenResult.local_layout_exact` says whether they can be compared).
"""
from __future__ import annotations

import operator
from dataclasses import dataclass, field

import numpy as np

from . import isa

NULL_GUARD = 256  # bytes below this are never valid global addresses
ALIGN = 256  # local memory starts at the heap end rounded up to this
WORD = 0xFFFFFFFF
ARCH_COUNTERS = ("warp_insts", "thread_insts", "pred_on_thread_insts", "mem_requests", "branches",
                 "divergent_branches", "load_requests", "store_requests", "atomic_requests")
COUNTERS = ARCH_COUNTERS + ("shared_requests",)
CANONICAL_NAN = 0x7FC00000  # what fsqrt / frsq return for negative or NaN inputs
_LANES = np.arange(32)


class GoldenError(RuntimeError):
    """A launch the golden model cannot complete: fault, stack overflow, hang, bad pc."""

    def __init__(self, kind: str, kernel: str, pc: int = -1, warp: int = -1, block: int = -1, lane: int = -1,
                 address: int | None = None, detail: str = ""):
        self.kind, self.kernel, self.pc, self.warp, self.block = kind, kernel, pc, warp, block
        self.lane, self.address, self.detail = lane, address, detail
        text = f"kernel {kernel!r}: {kind}"
        if pc >= 0:
            text += f", pc {pc}"
        if warp >= 0:
            text += f", warp slot {warp} (block {block})"
        if lane >= 0:
            text += f", lane {lane}"
        if address is not None:
            text += f", address {address:#x}"
        super().__init__(text + (f" ({detail})" if detail else ""))


@dataclass
class GoldenResult:
    memory: np.ndarray  # final device memory (uint32 words): the heap, then this launch's local memory
    local_base: int  # byte address where local memory starts
    local_layout_exact: bool  # every block ran in the block slot the engine gives it (one wave)
    regions: list
    counters: dict  # region -> {counter: value} for COUNTERS
    active_lane_histogram: dict  # region -> 33 counts of active lanes per warp instruction
    per_pc: dict  # {"warp_insts": [...], "thread_insts": [...]} per instruction

    def architectural(self) -> dict:
        """Same keys and shape as KernelStats.architectural()."""
        return {r: {k: c[k] for k in ARCH_COUNTERS} for r, c in self.counters.items()}

    def total(self, counter: str) -> int:
        return sum(c[counter] for c in self.counters.values())


# ---- lane-wise semantics ------------------------------------------------------------------------------
def _s(x: int) -> int:
    """uint32 bits -> signed int32 value."""
    return x - (1 << 32) if x & 0x80000000 else x


# integer rows: Python ints per lane, so there is no overflow to think about; results are masked
_INT = {
    "mov": lambda a, b, c: b,
    "iadd": lambda a, b, c: a + b,
    "isub": lambda a, b, c: a - b,
    "imul": lambda a, b, c: a * b,
    "imad": lambda a, b, c: a * b + c,
    "shl": lambda a, b, c: a << (b & 31),
    "shr": lambda a, b, c: a >> (b & 31),
    "sra": lambda a, b, c: _s(a) >> (b & 31),
    "and": lambda a, b, c: a & b,
    "or": lambda a, b, c: a | b,
    "xor": lambda a, b, c: a ^ b,
    "not": lambda a, b, c: ~a,
    "imin": lambda a, b, c: min(_s(a), _s(b)),
    "imax": lambda a, b, c: max(_s(a), _s(b)),
    "umin": lambda a, b, c: min(a, b),
    "umax": lambda a, b, c: max(a, b),
    "imin3": lambda a, b, c: min(_s(a), _s(b), _s(c)),
    "imax3": lambda a, b, c: max(_s(a), _s(b), _s(c)),
    "vminmax": lambda a, b, c: max(min(_s(a), _s(b)), _s(c)),
    "vmaxmin": lambda a, b, c: min(max(_s(a), _s(b)), _s(c)),
    "popc": lambda a, b, c: bin(a).count("1"),
    "fabs": lambda a, b, c: a & 0x7FFFFFFF,
    "fneg": lambda a, b, c: a ^ 0x80000000,
}


def _f(u: np.ndarray) -> np.ndarray:
    return u.view(np.float32)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, np.float32).view(np.uint32)


def _fmin(x, y):
    # fminf: a NaN operand loses; otherwise min(x, y) as Python and the engine order it: x unless y < x
    return np.where(np.isnan(x), y, np.where(np.isnan(y), x, np.where(y < x, y, x)))


def _fmax(x, y):
    return np.where(np.isnan(x), y, np.where(np.isnan(y), x, np.where(y > x, y, x)))


def _f2i(x: float) -> int:
    if x != x:
        return 0
    return int(min(max(x, -2147483648.0), 2147483647.0))  # int() truncates toward zero


def _f2u(x: float) -> int:
    if x != x or x <= 0.0:
        return 0
    return int(min(x, 4294967295.0))


def _frcp(x: np.ndarray) -> np.ndarray:
    # 1/x in float64 rounded once to float32 is the correctly rounded float32 quotient
    # (53 >= 2 * 24 + 2); 1/(+-0) = +-inf
    wide = x.astype(np.float64)
    return np.where(x == 0, np.copysign(np.inf, wide), 1.0 / np.where(x == 0, 1.0, wide)).astype(np.float32)


def _fsqrt(x: np.ndarray) -> np.ndarray:
    root = np.sqrt(np.where(x >= 0, x.astype(np.float64), 0.0)).astype(np.float32)
    return np.where(x >= 0, _bits(root), np.uint32(CANONICAL_NAN)).view(np.float32)


def _frsq(x: np.ndarray) -> np.ndarray:
    wide = np.where(x > 0, x.astype(np.float64), 1.0)
    r = _bits((1.0 / np.sqrt(wide)).astype(np.float32))
    r = np.where(x == 0, _bits(np.float32(np.inf)), r)  # +0 and -0
    return np.where((x > 0) | (x == 0), r, np.uint32(CANONICAL_NAN)).view(np.float32)


# float rows: numpy float32 arrays (IEEE round to nearest, denormals kept)
_FLOAT = {
    "fadd": lambda x, y, z: x + y,
    "fsub": lambda x, y, z: x - y,
    "fmul": lambda x, y, z: x * y,
    # the float64 product of two float32 is exact; one rounding to float64 for the sum, then float32
    "ffma": lambda x, y, z: (x.astype(np.float64) * y.astype(np.float64) + z.astype(np.float64)).astype(np.float32),
    "fmin": lambda x, y, z: _fmin(x, y),
    "fmax": lambda x, y, z: _fmax(x, y),
    "frcp": lambda x, y, z: _frcp(x),
    "fsqrt": lambda x, y, z: _fsqrt(x),
    "frsq": lambda x, y, z: _frsq(x),
}
# conversions: uint32 bits in, uint32 bits out
_CONVERT = {
    # int32 and uint32 are exact in float64; one rounding to float32
    "i2f": lambda a: _bits(a.view(np.int32).astype(np.float64).astype(np.float32)),
    "u2f": lambda a: _bits(a.astype(np.float64).astype(np.float32)),
    "f2i": lambda a: np.array([_f2i(float(v)) & WORD for v in _f(a)], np.uint32),
    "f2u": lambda a: np.array([_f2u(float(v)) for v in _f(a)], np.uint32),
}
_CMP = (operator.eq, operator.ne, operator.lt, operator.le, operator.gt, operator.ge)  # order of isa.CMP_NAMES
_PRED = {"pand": operator.and_, "por": operator.or_, "pxor": operator.xor}
_SHFL = {
    "shfl.idx": lambda lane, k: k & 31,
    "shfl.up": lambda lane, k: lane - k,
    "shfl.down": lambda lane, k: lane + k,
    "shfl.xor": lambda lane, k: lane ^ (k & 31),
}
_CONTROL = ("bra", "ssy", "brk", "cont", "exit", "bar", "nop")
_OTHER = ("sel", "isetp", "usetp", "fsetp", "pnot", "pset", "vote.any", "vote.all", "ballot", "s2r", "ldparam",
          "warpsync")


def implemented_ops() -> set[str]:
    """Names of the opcode rows this model gives semantics to (a test compares it with isa.OPS)."""
    names = set(_INT) | set(_FLOAT) | set(_CONVERT) | set(_PRED) | set(_SHFL) | set(_CONTROL) | set(_OTHER)
    names |= {op.name for op in isa.OPS if op.is_memory}
    return names


# ---- machine state --------------------------------------------------------------------------------------
@dataclass
class _Entry:
    pc: int
    rpc: int
    mask: np.ndarray  # bool (32,)


@dataclass
class _Warp:
    slot: int  # global warp slot: sm * max_warps_per_sm + warp slot within the SM
    in_block: int
    block: "_Block"
    regs: np.ndarray  # uint32 (n_regs, 32)
    preds: np.ndarray  # bool (n_preds, 32)
    stack: list = field(default_factory=list)
    at_barrier: bool = False
    done: bool = False


@dataclass
class _Block:
    ctaid: int
    sm: int
    slot: int  # block slot within the SM
    shared: np.ndarray  # uint32 words, zero at block start
    warps: list = field(default_factory=list)
    live: int = 0
    arrived: int = 0


def _pack_params(program, params) -> list[int]:
    names = list(program.params)
    if params is None:
        params = {}
    if isinstance(params, dict):
        if sorted(params) != sorted(names):
            raise ValueError(f"{program.name}: parameters {names}, got {sorted(params)}")
        values = [params[n] for n in names]
    else:
        values = list(params)
        if len(values) != len(names):
            raise ValueError(f"{program.name}: expects {len(names)} parameters {names}, got {len(values)}")
    out = []
    for v in values:
        if isinstance(v, (float, np.floating)):
            out.append(isa.f32_bits(float(v)) & WORD)
        else:
            out.append(int(v) & WORD)
    return out


class _Launch:
    def __init__(self, program, config, grid, block, params, memory, heap_end, max_warp_insts):
        if not isinstance(grid, (int, np.integer)) or grid < 1:
            raise ValueError(f"{program.name}: grid must be a positive integer, got {grid!r}")
        if not isinstance(block, (int, np.integer)) or not 1 <= block <= config.max_threads_per_block:
            raise ValueError(f"{program.name}: block must be 1..{config.max_threads_per_block} threads, got {block!r}")
        for pc, row in enumerate(program.code):
            if int(row[isa.F_OP]) not in isa.BY_CODE:
                raise ValueError(f"{program.name} pc {pc}: unknown opcode {int(row[isa.F_OP])}")
        self.p = program
        self.code = [[int(x) for x in row] for row in program.code]
        self.ops = [isa.BY_CODE[row[isa.F_OP]] for row in self.code]
        self.grid, self.block_threads = int(grid), int(block)
        self.params = _pack_params(program, params)
        occ = config.occupancy(int(block), program.n_regs, program.shared_bytes)
        self.blocks_per_sm, self.warps_per_block = occ["blocks_per_sm"], occ["warps_per_block"]
        self.n_sm, self.warps_per_sm = config.n_sm, config.max_warps_per_sm
        self.depth = config.simt_stack_depth
        self.max_warp_insts = max_warp_insts
        mem = np.asarray(memory, np.uint32).ravel()
        heap_end = 4 * len(mem) if heap_end is None else int(heap_end)
        self.local_base = -(-heap_end // ALIGN) * ALIGN
        self.local_words = program.local_bytes // 4
        self.shared_words = -(-program.shared_bytes // 4)
        n_slots = self.n_sm * self.warps_per_sm
        end_words = self.local_base // 4 + n_slots * self.local_words * 32
        self.mem = np.zeros(max(len(mem), end_words), np.uint32)
        self.mem[:len(mem)] = mem
        regions = list(program.regions)
        self.regions = regions
        self.ctr = {r: {k: 0 for k in COUNTERS} for r in regions}
        self.hist = {r: [0] * 33 for r in regions}
        self.pc_warp = [0] * len(self.code)
        self.pc_thread = [0] * len(self.code)
        self.steps = 0
        self.blocks: dict[tuple[int, int], _Block] = {}  # (sm, block slot) -> resident block
        self.next_block = 0
        self.later_wave = False

    # -- blocks ----------------------------------------------------------------------------------
    def start_block(self, sm: int, slot: int) -> None:
        p = self.p
        blk = _Block(ctaid=self.next_block, sm=sm, slot=slot, shared=np.zeros(max(1, self.shared_words), np.uint32))
        self.next_block += 1
        for k in range(self.warps_per_block):
            lanes = min(32, self.block_threads - 32 * k)
            w = _Warp(slot=sm * self.warps_per_sm + slot * self.warps_per_block + k, in_block=k, block=blk,
                      regs=np.zeros((p.n_regs, 32), np.uint32), preds=np.zeros((p.n_preds, 32), bool))
            w.stack.append(_Entry(0, -1, _LANES < lanes))
            blk.warps.append(w)
        blk.live = len(blk.warps)
        self.blocks[(sm, slot)] = blk

    def run(self) -> GoldenResult:
        for slot in range(self.blocks_per_sm):  # the first wave: block b -> SM b % n_sm, slot b // n_sm
            for sm in range(self.n_sm):
                if self.next_block < self.grid:
                    self.start_block(sm, slot)
        while self.blocks:
            ran = False
            for key in sorted(self.blocks):
                blk = self.blocks[key]
                for w in blk.warps:
                    if w.done or w.at_barrier:
                        continue
                    self.step(w)
                    ran = True
                    self.after_step(blk)
            if not ran:
                w = next(w for b in self.blocks.values() for w in b.warps if not w.done)
                raise GoldenError("deadlock: every live warp waits at a barrier that cannot release", self.p.name,
                                  pc=w.stack[-1].pc, warp=w.slot, block=w.block.ctaid)
        return GoldenResult(memory=self.mem, local_base=self.local_base, local_layout_exact=not self.later_wave,
                            regions=self.regions, counters=self.ctr, active_lane_histogram=self.hist,
                            per_pc={"warp_insts": self.pc_warp, "thread_insts": self.pc_thread})

    def after_step(self, blk: _Block) -> None:
        if blk.live == 0:
            del self.blocks[(blk.sm, blk.slot)]
            if self.next_block < self.grid:
                self.later_wave = True
                self.start_block(blk.sm, blk.slot)
            return
        if blk.arrived > 0 and blk.arrived >= blk.live:  # warps are counted, not threads (Fermi/Kepler)
            blk.arrived = 0
            for w in blk.warps:
                w.at_barrier = False

    # -- one warp instruction ------------------------------------------------------------------------
    def fail(self, kind, w, pc, lane=-1, address=None, detail=""):
        raise GoldenError(kind, self.p.name, pc=pc, warp=w.slot, block=w.block.ctaid, lane=lane, address=address,
                          detail=detail)

    def step(self, w: _Warp) -> None:
        self.steps += 1
        if self.steps > self.max_warp_insts:
            self.fail("step limit: the kernel did not finish", w, w.stack[-1].pc,
                      detail=f"{self.max_warp_insts} warp instructions")
        top = w.stack[-1]
        pc = top.pc
        row = self.code[pc]
        op = self.ops[pc]
        mask = top.mask
        emask = mask
        if row[isa.F_GUARD] >= 0:
            g = w.preds[row[isa.F_GUARD]]
            emask = mask & (~g if row[isa.F_GNEG] else g)
        region = self.regions[row[isa.F_REGION]]
        c = self.ctr[region]
        active = int(mask.sum())
        c["warp_insts"] += 1
        c["thread_insts"] += active
        c["pred_on_thread_insts"] += int(emask.sum())
        self.hist[region][active] += 1
        self.pc_warp[pc] += 1
        self.pc_thread[pc] += active
        next_pc = pc + 1
        if op.name in _CONTROL:
            next_pc = self.control(w, op.name, row, pc, mask, emask, c)
        elif op.is_memory:
            if emask.any():
                self.memory(w, op, row, pc, emask)
                c[("load_requests", "store_requests", "atomic_requests")[self.mem_kind(op)]] += 1
                c["shared_requests" if isa.mod_space(op.mod) == isa.SPACE_SHARED else "mem_requests"] += 1
        elif emask.any():
            self.alu(w, op, row, emask)
        if next_pc is not None:
            w.stack[-1].pc = next_pc
        while w.stack and (not w.stack[-1].mask.any() or w.stack[-1].pc == w.stack[-1].rpc):
            w.stack.pop()  # reached its reconvergence point, or no lanes left
        if not w.stack:
            w.done = True
            w.block.live -= 1
            return
        npc = w.stack[-1].pc
        if not 0 <= npc < len(self.code):
            self.fail("pc out of range", w, npc, detail=f"program has {len(self.code)} instructions")

    # -- control flow (docs/engine.md, "The IPDOM reconvergence stack") -----------------------------------
    def push_room(self, w, n, pc):
        if len(w.stack) + n > self.depth:
            self.fail("SIMT reconvergence stack overflow", w, pc, detail=f"depth {self.depth}")

    def control(self, w, name, row, pc, mask, emask, c):
        top = w.stack[-1]
        target = row[isa.F_TARGET]
        if name == "bra":
            c["branches"] += 1
            taken, not_taken = emask, mask & ~emask
            if not taken.any():
                return pc + 1
            if not not_taken.any():
                return target
            c["divergent_branches"] += 1
            r = row[isa.F_RECONV]
            if top.rpc == r:  # the entry already reconverges at r: split it in place
                if target == r:
                    top.mask = not_taken
                    return pc + 1
                if pc + 1 == r:
                    top.mask = taken
                    return target
                self.push_room(w, 1, pc)
                top.pc, top.mask = pc + 1, not_taken
                w.stack.append(_Entry(target, r, taken))
                return None
            paths = [(pc + 1, not_taken), (target, taken)]  # the taken path is on top: it runs first
            paths = [(start, lanes) for start, lanes in paths if start != r]  # lanes starting at r just wait
            self.push_room(w, len(paths), pc)
            top.pc = r  # this entry now waits at the reconvergence point with all its lanes
            for start, lanes in paths:
                w.stack.append(_Entry(start, r, lanes))
            return None
        if name == "ssy":
            self.push_room(w, 1, pc)
            top.pc = target
            w.stack.append(_Entry(pc + 1, target, mask.copy()))
            return None
        if name in ("brk", "cont"):
            if not emask.any():
                return pc + 1
            top.pc = pc + 1
            below = [i for i in range(len(w.stack) - 1) if w.stack[i].pc == target]
            if not below:
                self.fail("brk/cont without an enclosing loop entry", w, pc, detail=f"target {target}")
            for e in w.stack[below[-1] + 1:]:  # every entry above the loop's (nearest) ssy entry
                e.mask = e.mask & ~emask
            return None
        if name == "exit":
            for e in w.stack:
                e.mask = e.mask & ~emask
            return pc + 1
        if name == "bar":  # the warp arrives (whatever its guard), counted once
            w.at_barrier = True
            w.block.arrived += 1
            return pc + 1
        return pc + 1  # nop

    # -- ALU, SFU, compares, predicates, warp-wide operations ----------------------------------------------
    def alu(self, w, op, row, emask):
        name = op.name
        regs, preds = w.regs, w.preds
        d = row[isa.F_D]
        a = regs[row[isa.F_A]].copy()
        c = regs[row[isa.F_C]].copy()
        if row[isa.F_FLAGS] & isa.FLAG_B_IMM:
            b = np.full(32, row[isa.F_IMM] & WORD, np.uint32)
        else:
            b = regs[row[isa.F_B]].copy()
        if name in _INT:
            fn = _INT[name]
            r = np.array([fn(int(x), int(y), int(z)) & WORD for x, y, z in zip(a, b, c)], np.uint32)
        elif name in _FLOAT:
            with np.errstate(all="ignore"):
                r = _bits(_FLOAT[name](_f(a), _f(b), _f(c)))
        elif name in _CONVERT:
            with np.errstate(all="ignore"):
                r = _CONVERT[name](a)
        elif name == "sel":
            r = np.where(preds[row[isa.F_C]], a, b)
        elif name in ("isetp", "usetp", "fsetp"):
            cmp = _CMP[row[isa.F_MOD]]
            if name == "fsetp":
                res = [bool(cmp(x, y)) for x, y in zip(_f(a), _f(b))]
            elif name == "isetp":
                res = [cmp(_s(int(x)), _s(int(y))) for x, y in zip(a, b)]
            else:
                res = [cmp(int(x), int(y)) for x, y in zip(a, b)]
            preds[d] = np.where(emask, np.array(res), preds[d])
            return
        elif name in _PRED:
            preds[d] = np.where(emask, _PRED[name](preds[row[isa.F_A]], preds[row[isa.F_B]]), preds[d])
            return
        elif name == "pnot":
            preds[d] = np.where(emask, ~preds[row[isa.F_A]], preds[d])
            return
        elif name == "pset":
            preds[d] = np.where(emask, row[isa.F_IMM] != 0, preds[d])
            return
        elif name == "warpsync":  # the lanes are converged (the IPDOM stack): nothing to do
            return
        elif name in ("vote.any", "vote.all"):
            voting = preds[row[isa.F_A]][emask]
            preds[d] = np.where(emask, voting.any() if name == "vote.any" else voting.all(), preds[d])
            return
        elif name == "ballot":
            bits = sum(1 << lane for lane in range(32) if emask[lane] and preds[row[isa.F_A]][lane])
            r = np.full(32, bits, np.uint32)
        elif name in _SHFL:
            r = a.copy()
            for lane in range(32):
                src = _SHFL[name](lane, int(b[lane]))
                if 0 <= src < 32 and emask[src]:  # else (out of range, source not executing): own value
                    r[lane] = a[src]
        elif name == "s2r":
            r = np.array([self.special(w, row[isa.F_IMM], lane) & WORD for lane in range(32)], np.uint32)
        elif name == "ldparam":
            r = np.full(32, self.params[row[isa.F_IMM]], np.uint32)
        else:  # pragma: no cover - implemented_ops() and the coverage test keep this unreachable
            raise NotImplementedError(name)
        regs[d] = np.where(emask, r, regs[d])

    def special(self, w, sr, lane):
        blk = w.block
        tid = 32 * w.in_block + lane
        return {isa.SR_LANEID: lane, isa.SR_WARPID: w.in_block, isa.SR_TID: tid, isa.SR_NTID: self.block_threads,
                isa.SR_CTAID: blk.ctaid, isa.SR_NCTAID: self.grid, isa.SR_LANEMASK_LT: (1 << lane) - 1,
                isa.SR_SMID: blk.sm, isa.SR_CLOCK: self.steps,
                isa.SR_GTID: blk.ctaid * self.block_threads + tid}[sr]

    # -- memory ----------------------------------------------------------------------------------------------
    @staticmethod
    def mem_kind(op) -> int:
        """0 load, 1 store, 2 atomic."""
        return 0 if op.name.startswith("ld.") else (1 if op.name.startswith("st.") else 2)

    def memory(self, w, op, row, pc, emask):
        space, width, atom = isa.mod_space(op.mod), isa.mod_width(op.mod), isa.mod_atom(op.mod)
        kind = self.mem_kind(op)
        regs = w.regs
        nbytes = 4 * width
        for lane in range(32):  # lane order: lane 0's effect is seen by lane 1 (atomics, same-word stores)
            if not emask[lane]:
                continue
            addr = int(regs[row[isa.F_A], lane]) + row[isa.F_IMM]
            if addr % nbytes:
                self.fail("misaligned address", w, pc, lane, addr, f"access of {nbytes} bytes")
            for k in range(width):
                byte = addr + 4 * k
                if space == isa.SPACE_SHARED:
                    if not 0 <= byte < 4 * self.shared_words:
                        self.fail("shared memory address out of range", w, pc, lane, addr,
                                  f"block has {4 * self.shared_words} bytes")
                    store, index = w.block.shared, byte // 4
                elif space == isa.SPACE_LOCAL:
                    if not 0 <= byte < 4 * self.local_words:
                        self.fail("local memory address out of range", w, pc, lane, addr,
                                  f"thread has {4 * self.local_words} bytes")
                    # word j of lane l of warp slot g: consecutive lanes' same word are adjacent
                    store = self.mem
                    index = self.local_base // 4 + (w.slot * self.local_words + byte // 4) * 32 + lane
                else:  # global and read-only: anywhere in [NULL_GUARD, local_base)
                    if not NULL_GUARD <= byte < self.local_base:
                        self.fail("address out of range", w, pc, lane, addr,
                                  f"valid: {NULL_GUARD:#x}..{self.local_base:#x}")
                    store, index = self.mem, byte // 4
                if kind == 0:
                    regs[row[isa.F_D] + k, lane] = store[index]
                elif kind == 1:
                    store[index] = regs[row[isa.F_B] + k, lane]
                else:
                    old = int(store[index])
                    v = int(regs[row[isa.F_B], lane])
                    if atom == isa.ATOM_ADD:
                        new = old + v
                    elif atom == isa.ATOM_INC:
                        new = 0 if old >= v else old + 1
                    elif atom == isa.ATOM_MIN:
                        new = min(_s(old), _s(v))
                    elif atom == isa.ATOM_MAX:
                        new = max(_s(old), _s(v))
                    elif atom == isa.ATOM_EXCH:
                        new = v
                    else:  # cas
                        new = int(regs[row[isa.F_C], lane]) if old == v else old
                    store[index] = new & WORD
                    regs[row[isa.F_D], lane] = old


def run(program, config, grid: int, block: int, params=None, memory=None, heap_end: int | None = None,
        max_warp_insts: int = 10_000_000) -> GoldenResult:
    """Execute `program` on `grid` blocks of `block` threads of the machine `config` (only its shape
    is used), starting from the device-memory image `memory` (uint32 words; bytes below
    `heap_end`, default all of it, are the heap). Returns the final memory image (heap and this
    launch's local memory) and the architectural counters. Raises GoldenError for faults, stack
    overflow, bad pcs, barrier deadlock and kernels that run past `max_warp_insts`."""
    if memory is None:
        memory = np.zeros(NULL_GUARD // 4, np.uint32)
    return _Launch(program, config, grid, block, params, memory, heap_end, max_warp_insts).run()
