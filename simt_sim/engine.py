"""The cycle loop: one jitted entry (`simulate`) runs a whole launch, and one jitted function
per unit does each concern, over the named state records of state.py:

  blocks      launch_block, retire_warp, release_barrier      block dispatch and residency
  selection   select_warp (+ policy_key per policy)          warp schedulers: LRR, GTO, two-level
  sampling    flush_samples, credit_wait, wake_sm            warp-state samples, scheduler states
  issue       issue_instruction                              counters, unit initiation, dispatch by kind
  units       execute_alu, execute_predicate, execute_warp_op, memory.memory_op
  SIMT stack  simt_branch, simt_ssy, simt_brk_cont, simt_exit, simt_pop
  scoreboard  scoreboard_ready                               when the warp's next instruction may issue

Opcodes are dispatched from the ISA table: Prog.op_kind[pc] (isa.op_kind) picks the unit, and
each unit names every opcode it executes; a code it does not know is an error (E_BAD_OPCODE),
never a neighbour's semantics. Functional semantics are executed at issue for the active
lanes; timing is separate (register ready times from latencies and memory completion times).
Functional-only mode (icfg[IC_TIMING] == 0) runs the same semantics with unit latencies and no
memory hierarchy; tests compare it, and the timing mode, with an independent golden model
(simt_sim/naive.py).

Speed: the hot units are inlined into the loop (numba inline="always") and unpack the record
fields they use at their top, so the loop makes no reference-count calls and creates no array
views; the memory levels are ordinary calls (a few arrays each, once per transaction). A launch
returns to Python every IC_PAUSE_STEPS scheduler visits (Ctrl-C, wall-clock budget) and resumes
from the loop state kept in Counters.loop.
"""
from __future__ import annotations

import numpy as np

from . import isa
from .bits import popcount32
from .jit import inline_unit, prefetch_row, unit
from . import knobs as K
from .knobs import *  # noqa: F401,F403  (IC_*/FC_* are part of the engine's interface)
from .knobs import POLICY_GTO, POLICY_LRR, POLICY_TWO_LEVEL
from .memory import _set_error, memory_op, mshr_all_busy, mshr_next_free
from .state import (LF_LAST_COMPLETION, LS_AGE, LS_BLOCKS_DONE, LS_CYCLE, LS_DONE, LS_LAST_ISSUE, LS_NEXT_BLOCK,
                    LS_STAMP, LS_STARTED)

# ---- per-region counters (ctr[region, ...]) -------------------------------------------------------
(C_WARP_INSTS, C_THREAD_INSTS, C_PRED_ON_THREAD_INSTS, C_ISSUE_SLOTS, C_REPLAYS, C_MEM_REQUESTS,
 C_MEM_TRANSACTIONS, C_MEM_SECTORS, C_SHARED_REPLAYS, C_LOAD_REQUESTS, C_STORE_REQUESTS, C_ATOMIC_REQUESTS,
 C_BRANCHES, C_DIVERGENT_BRANCHES, C_SHARED_REQUESTS) = range(15)
N_COUNTERS = 15
# ---- warp states per cycle (stall[region, ...]; ncu-like "warp state" samples) ----
(WS_SELECTED, WS_NOT_SELECTED, WS_SCOREBOARD, WS_MEMORY, WS_BARRIER, WS_UNIT_BUSY, WS_MSHR,
 WS_REPLAY) = range(8)
N_WARP_STATES = 8
# ---- scheduler outcome per cycle (sched_stall[...]) ----------------------------------------------
SS_ISSUED, SS_IDLE = 0, 8  # otherwise the warp state of the warp closest to issuing
N_SCHED_STATES = 9
# ---- global counters (gctr) ---------------------------------------------------------------------------
G_CYCLES, G_ISSUE_CYCLES, G_RESIDENT_WARP_CYCLES, G_LAST_ISSUE, G_LAST_COMPLETION, G_BLOCKS_DONE, G_DUAL_ISSUES, \
    G_SKIPPED_CYCLES, G_STEPS = range(9)
N_GCTR = 9
# ---- error codes (err[0]); err = [code, pc, warp slot, lane, address, cycle, block, extra] --------
E_OK, E_ADDR_RANGE, E_MISALIGNED, E_STACK_OVERFLOW, E_MAX_CYCLES, E_DEADLOCK, E_PC_RANGE, E_SHARED_RANGE, \
    E_LOCAL_RANGE, E_NO_PROGRESS, E_BRK_NO_LOOP, E_ALLOC_RANGE, E_BAD_OPCODE, E_WALL_CLOCK = range(14)
from . import memory as _M  # noqa: E402
assert (_M.E_ADDR_RANGE, _M.E_MISALIGNED, _M.E_SHARED_RANGE, _M.E_LOCAL_RANGE, _M.E_ALLOC_RANGE) == \
    (E_ADDR_RANGE, E_MISALIGNED, E_SHARED_RANGE, E_LOCAL_RANGE, E_ALLOC_RANGE)
# ---- what simulate returns ----------------------------------------------------------------------------
RUN_DONE, RUN_PAUSED, RUN_ERROR = 0, 1, 2

W_FREE, W_ACTIVE, W_BARRIER = 0, 1, 2
# Scheds.next_op: a warp's next instruction's unit (low bits), whether it is a load that can miss, whether
# the warp waits on memory (Warps.wait), its state (W_*; 0 for a free slot) and its next instruction's region:
# everything a scan needs of the warp, in one row per scheduler
NEXT_OP_UNIT_MASK, NEXT_OP_CAN_MISS, NEXT_OP_WAIT_MEM, NEXT_OP_STATE_SHIFT, NEXT_OP_REGION_SHIFT = 15, 16, 32, 6, 8
NEXT_OP_STATE_MASK = 3 << NEXT_OP_STATE_SHIFT
assert len(isa.UNIT_NAMES) <= NEXT_OP_UNIT_MASK + 1 and W_BARRIER <= 3
INF_CYCLE = np.int64(1) << 62
FULL = np.uint32(0xFFFFFFFF)
# which blocked warp explains an idle scheduler: replays, then unit, MSHR, scoreboard, memory, barrier
# (indexed by WS_*; lower = closer to issuing)
STATE_PRIORITY = (9, 9, 3, 4, 5, 1, 2, 0, 9)


# =====================================================================================================
# blocks: dispatch, residency, barriers
# =====================================================================================================
@unit
def launch_block(sm, j, ctaid, cycle, prog, icfg, warps, blocks, sch, gctr, age_counter):
    """Place block `ctaid` in block slot j of SM sm: its warps start at pc 0 with all threads.
    They are the youngest warps of their schedulers: appended to each one's age order."""
    W = icfg[K.IC_MAX_WARPS]
    NS = icfg[K.IC_N_SCHED]
    BPS = icfg[K.IC_BLOCKS_PER_SM]
    WPB = icfg[K.IC_WARPS_PER_BLOCK]
    TPB = icfg[K.IC_THREADS_PER_BLOCK]
    regs_u = warps.regs_u
    preds = warps.preds
    reg_ready = warps.reg_ready
    reg_mem = warps.reg_mem
    pred_ready = warps.pred_ready
    bslot = sm * BPS + j
    gctr[G_RESIDENT_WARP_CYCLES] -= cycle * WPB  # each warp adds its finish cycle when it exits
    blocks.state[bslot] = 1
    blocks.ctaid[bslot] = ctaid
    blocks.live[bslot] = WPB
    blocks.bar[bslot] = 0
    for k in range(WPB):
        g = sm * W + j * WPB + k
        q = sm * NS + (j * WPB + k) % NS
        sch.age_order[q, sch.age_count[q]] = (j * WPB + k) // NS
        sch.age_count[q] += 1
        sch.elig[q, (j * WPB + k) // NS] = cycle
        sch.next_op[q, (j * WPB + k) // NS] = next_op_code(0, prog, W_ACTIVE, 0)
        warps.state[g] = W_ACTIVE
        warps.block[g] = bslot
        warps.age[g] = age_counter + k
        warps.ready[g] = cycle
        warps.last_issue[g] = cycle
        warps.wait[g] = 0
        warps.inner[g] = 0
        for r in range(regs_u.shape[1]):
            for lane in range(32):
                regs_u[g, r, lane] = 0
            reg_ready[g, r] = 0
            reg_mem[g, r] = 0
        for p in range(preds.shape[1]):
            preds[g, p] = 0
            pred_ready[g, p] = 0
        n_threads = min(32, TPB - k * 32)
        warps.st_top[g] = 1
        warps.st_pc[g, 0] = 0
        warps.st_rpc[g, 0] = -1
        warps.st_mask[g, 0] = FULL if n_threads == 32 else np.uint32((np.uint32(1) << np.uint32(n_threads)) -
                                                                      np.uint32(1))
    return age_counter + WPB


@inline_unit
def release_barrier(sm, bslot, cycle, icfg, fcfg, warps, blocks, sch):
    """Every live warp of the block has arrived: release them (after the barrier latency)."""
    W = icfg[K.IC_MAX_WARPS]
    NS = icfg[K.IC_N_SCHED]
    BPS = icfg[K.IC_BLOCKS_PER_SM]
    WPB = icfg[K.IC_WARPS_PER_BLOCK]
    blocks.bar[bslot] = 0
    local = (bslot % BPS) * WPB
    base = sm * W + local
    for k2 in range(WPB):
        if warps.state[base + k2] == W_BARRIER:
            warps.state[base + k2] = W_ACTIVE
            warps.ready[base + k2] = max(warps.ready[base + k2], cycle + np.int64(fcfg[K.FC_BAR_LAT]))
            q2 = sm * NS + (local + k2) % NS  # its scheduler, and its index there
            k = (local + k2) // NS
            sch.elig[q2, k] = warps.ready[base + k2]
            sch.next_op[q2, k] = (sch.next_op[q2, k] & ~NEXT_OP_STATE_MASK) | (W_ACTIVE << NEXT_OP_STATE_SHIFT)
    wake_sm(sm, cycle, icfg[K.IC_N_SCHED], sch)


# =====================================================================================================
# sampling: warp-state samples and exact scheduler states
# =====================================================================================================
@inline_unit
def flush_samples(q, cycle, sch, stall):
    """Credit a scheduler's last warp-state sample for the cycles since it was taken."""
    vec = sch.vec
    dt = cycle - sch.since[q]
    for r in range(stall.shape[0]):
        for k in range(stall.shape[1]):
            stall[r, k] += vec[q, r, k] * dt
            vec[q, r, k] = 0
    sch.since[q] = cycle


@inline_unit
def credit_wait(q, cycle, sch, sched_stall):
    """Credit the scheduler state held since the last scan (exact scheduler-cycle accounting)."""
    reason = sch.wait_reason[q]
    if reason >= 0 and cycle > sch.wait_since[q]:
        sched_stall[reason] += cycle - sch.wait_since[q]
    sch.wait_reason[q] = -1


@unit
def wake_sm(sm, cycle, NS, sch):
    """Barrier releases and block launches make warps of every scheduler of the SM ready (and
    change what a warp-state sample would see: take a fresh one). A scheduler in the middle of an
    issue slot is visited when the slot ends."""
    q_next = sch.next
    for s in range(NS):
        t = max(cycle + 1, sch.busy[sm, s])
        q_next[sm * NS + s] = min(q_next[sm * NS + s], t)
        sch.sample_at[sm * NS + s] = min(sch.sample_at[sm * NS + s], t)
        sch.sm_next[sm] = min(sch.sm_next[sm], q_next[sm * NS + s])


# =====================================================================================================
# selection: which warp a scheduler issues from
# =====================================================================================================
@inline_unit
def mshr_full(ms, sch, sm, cycle):
    """No MSHR of the SM is free at `cycle`."""
    return mshr_all_busy(ms.mshr, sm, cycle)


@inline_unit
def next_op_code(pc, prog, state, wait_mem):
    """What the selections need of a warp whose next instruction is at pc (Scheds.next_op): the
    instruction's unit, whether it is a load that can miss, whether the warp waits on memory, its
    state and the instruction's region."""
    return prog.op_unit[pc] | (NEXT_OP_CAN_MISS if prog.can_miss[pc] != 0 else 0) | \
        (NEXT_OP_WAIT_MEM if wait_mem != 0 else 0) | (np.int64(state) << NEXT_OP_STATE_SHIFT) | \
        (np.int64(prog.region[pc]) << NEXT_OP_REGION_SHIFT)


@inline_unit
def next_op_state(op):
    """The warp state (W_*) a Scheds.next_op entry records."""
    return (op >> NEXT_OP_STATE_SHIFT) & 3


@inline_unit
def issuable_now(q, k, sm, s, cycle, timing, elig, next_op, unit_free, ms, sch):
    """Warp k of scheduler q may issue at `cycle`: active, its operands ready, its next
    instruction's unit free and, for a load that can miss, an MSHR free (the fast selections'
    test, on the scheduler's mirror rows Scheds.elig / next_op; the full scan makes the same
    tests one by one on the same rows to record which one failed)."""
    if elig[q, k] > cycle:
        return False
    op = next_op[q, k]
    if unit_free[sm, s, op & NEXT_OP_UNIT_MASK] >= cycle + 1:
        return False
    return not (timing and op & NEXT_OP_CAN_MISS != 0 and mshr_full(ms, sch, sm, cycle))


@inline_unit
def policy_key(policy, kk, k, last, age):
    """Priority of an eligible warp (lower issues first). LRR and the two-level scheduler's
    inner round robin: scan order kk from the warp after the last issued one; GTO: the last
    issued warp, then the oldest."""
    if policy == POLICY_GTO:
        return -1 if k == last else age
    return kk


@inline_unit
def select_warp(q, sm, s, cycle, sample, timing, prog, icfg, warps, sch, ms, scr):
    """Scan scheduler q's warps. Returns (best warp slot or -1, its index k within the scheduler,
    any warp resident, closest warp state of a blocked scheduler, next event time, warps scanned).
    The (region, state) of each scanned warp is left in scr.scan_region / scr.scan_reason."""
    W = icfg[K.IC_MAX_WARPS]
    NS = icfg[K.IC_N_SCHED]
    n_ws = W // NS
    policy = icfg[K.IC_POLICY]
    two_level_k = icfg[K.IC_TWO_LEVEL_ACTIVE]
    w_inner = warps.inner
    w_age = warps.age
    unit_free = sch.unit_free
    inner_count = sch.inner_count
    elig = sch.elig
    next_op = sch.next_op
    scan_region = scr.scan_region
    scan_reason = scr.scan_reason
    next_ev = INF_CYCLE
    sched_blocked = sch.busy[sm, s] > cycle
    if sched_blocked:
        next_ev = min(next_ev, sch.busy[sm, s])
    best = -1
    best_key = INF_CYCLE
    best_k = 0
    any_active = False
    closest = SS_IDLE
    last = sch.last[sm, s]
    start_k = last + 1
    if not sample and start_k > 0 and not sched_blocked and policy != POLICY_TWO_LEVEL:
        # greedy fast path: the warp that issued last may issue again
        g = sm * W + s + (start_k - 1) * NS
        if elig[q, start_k - 1] <= cycle:
            op = next_op[q, start_k - 1]
            if not timing or (unit_free[sm, s, op & NEXT_OP_UNIT_MASK] < cycle + 1 and not (
                    op & NEXT_OP_CAN_MISS != 0 and mshr_full(ms, sch, sm, cycle))):
                if not timing or policy == POLICY_GTO:
                    best = g
                    best_k = start_k - 1
                    any_active = True
    if best < 0 and not sample and not sched_blocked and policy == POLICY_GTO:
        # fast GTO selection: the greedy warp (above) was not eligible, so the oldest eligible warp
        # issues; visiting the warps oldest first, the first eligible one is it (ages are unique)
        age_order = sch.age_order
        for i in range(sch.age_count[q]):
            k = age_order[q, i]
            if issuable_now(q, k, sm, s, cycle, timing, elig, next_op, unit_free, ms, sch):
                return sm * W + s + k * NS, k, True, closest, next_ev, 0
    elif best < 0 and not sample and not sched_blocked and policy == POLICY_LRR:
        # fast LRR selection: the full scan's order and eligibility tests, without per-warp state
        # records (which only a sample or a visit that issues nothing needs); the first eligible
        # warp after the last issued one issues. If none is, the full scan below runs and records why.
        k = start_k - 1
        for kk in range(n_ws):
            k += 1
            if k >= n_ws:
                k = 0
            if next_op_state(next_op[q, k]) == W_FREE:
                continue
            any_active = True
            if issuable_now(q, k, sm, s, cycle, timing, elig, next_op, unit_free, ms, sch):
                return sm * W + s + k * NS, k, True, closest, next_ev, 0
        any_active = False
        best_key = INF_CYCLE
    k = start_k - 1
    n_scan = 0
    for kk in range(n_ws if best < 0 else 0):
        k += 1  # round-robin order starting after the last issued warp
        if k >= n_ws:
            k = 0
        # the scheduler's mirror rows say everything the scan needs of warp k (its own state line, stack
        # and program entries are far apart in the host's memory)
        op = next_op[q, k]
        state = next_op_state(op)
        if state == W_FREE:
            continue
        any_active = True
        g = sm * W + s + k * NS
        if policy == POLICY_TWO_LEVEL and w_inner[g] == 0 and inner_count[sm, s] < two_level_k \
                and state == W_ACTIVE:
            w_inner[g] = 1  # join the two-level scheduler's active set
            inner_count[sm, s] += 1
        ready = elig[q, k]  # the warp's ready time while it is active
        if state == W_BARRIER:
            reason = WS_BARRIER
        elif ready > cycle:
            reason = WS_MEMORY if op & NEXT_OP_WAIT_MEM != 0 else WS_SCOREBOARD
            next_ev = min(next_ev, ready)
        elif sched_blocked:
            reason = WS_REPLAY
        else:
            u = op & NEXT_OP_UNIT_MASK
            if unit_free[sm, s, u] >= cycle + 1:
                reason = WS_UNIT_BUSY
                next_ev = min(next_ev, np.int64(np.floor(unit_free[sm, s, u])))
            elif timing and op & NEXT_OP_CAN_MISS != 0 and mshr_full(ms, sch, sm, cycle):
                reason = WS_MSHR
                next_ev = min(next_ev, np.int64(np.ceil(mshr_next_free(ms.mshr, sm))))
            elif policy == POLICY_TWO_LEVEL and w_inner[g] == 0:
                reason = WS_NOT_SELECTED  # ready, but outside the active set
            else:
                reason = WS_NOT_SELECTED
                key = policy_key(policy, kk, k, last, w_age[g])
                if key < best_key:
                    best_key = key
                    best = g
                    best_k = k
        scan_region[n_scan] = op >> NEXT_OP_REGION_SHIFT
        scan_reason[n_scan] = reason
        n_scan += 1
        if reason != WS_NOT_SELECTED and STATE_PRIORITY[reason] < STATE_PRIORITY[closest]:
            closest = reason
        if best >= 0 and not sample and policy == POLICY_LRR:
            break  # the first eligible warp in round-robin order issues
    return best, best_k, any_active, closest, next_ev, n_scan


# =====================================================================================================
# execution units
# =====================================================================================================
@inline_unit
def operand_b(b_imm, immu, g, b, warps, scr):
    """Where a lane-wise unit reads operand b: (uint32 rows, their float32 view, first index, row) with
    b = rows[first, row, lane]: warp g's register b, or an immediate written into all lanes of scratch
    row 1, which has the registers' array type, so that every opcode reads b one way."""
    if b_imm:
        lu = scr.lane_u
        for lane in range(32):
            lu[0, 1, lane] = immu
        return lu, scr.lane_f, 0, 1
    return warps.regs_u, warps.regs_f, g, b


@inline_unit
def compare_lanes(cmp, xs, g, a, ys, yg, yi):
    """All 32 lanes of x = xs[g, a, :] compared with y = ys[yg, yi, :] in the arrays' own type
    (float32 for fsetp, uint32 for usetp), as a lane mask. The comparison is chosen outside the
    lane loops, so that each loop is one straight reduction (LLVM vectorizes it)."""
    res = np.uint32(0)
    if cmp == isa.CMP_EQ:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] == ys[yg, yi, lane]) << np.uint32(lane)
    elif cmp == isa.CMP_NE:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] != ys[yg, yi, lane]) << np.uint32(lane)
    elif cmp == isa.CMP_LT:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] < ys[yg, yi, lane]) << np.uint32(lane)
    elif cmp == isa.CMP_LE:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] <= ys[yg, yi, lane]) << np.uint32(lane)
    elif cmp == isa.CMP_GT:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] > ys[yg, yi, lane]) << np.uint32(lane)
    else:
        for lane in range(32):
            res |= np.uint32(xs[g, a, lane] >= ys[yg, yi, lane]) << np.uint32(lane)
    return res


@inline_unit
def compare_lanes_signed(cmp, xs, g, a, ys, yg, yi):
    """compare_lanes for isetp: the 32-bit words compared as signed integers."""
    res = np.uint32(0)
    if cmp == isa.CMP_EQ:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) == np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    elif cmp == isa.CMP_NE:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) != np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    elif cmp == isa.CMP_LT:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) < np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    elif cmp == isa.CMP_LE:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) <= np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    elif cmp == isa.CMP_GT:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) > np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    else:
        for lane in range(32):
            res |= np.uint32(np.int32(xs[g, a, lane]) >= np.int32(ys[yg, yi, lane])) << np.uint32(lane)
    return res


@inline_unit
def execute_predicate(op, d, a, b, cmp, b_imm, immu, imm, g, mask, warps, scr):
    """Compares and predicate logic for the lanes in mask. Returns False for an unknown opcode."""
    regs_u = warps.regs_u
    regs_f = warps.regs_f
    preds = warps.preds
    res = np.uint32(0)
    if op == isa.OP_ISETP or op == isa.OP_USETP or op == isa.OP_FSETP:
        # every lane is compared (branch-free: divergent masks cost no mispredictions); the
        # inactive lanes' bits are dropped by the masked write below
        bu, bf, bg, bi = operand_b(b_imm, immu, g, b, warps, scr)
        if op == isa.OP_FSETP:
            res = compare_lanes(cmp, regs_f, g, a, bf, bg, bi)
        elif op == isa.OP_ISETP:
            res = compare_lanes_signed(cmp, regs_u, g, a, bu, bg, bi)
        else:
            res = compare_lanes(cmp, regs_u, g, a, bu, bg, bi)
    elif op == isa.OP_PAND:
        res = preds[g, a] & preds[g, b]
    elif op == isa.OP_POR:
        res = preds[g, a] | preds[g, b]
    elif op == isa.OP_PXOR:
        res = preds[g, a] ^ preds[g, b]
    elif op == isa.OP_PNOT:
        res = ~preds[g, a]
    elif op == isa.OP_PSET:
        res = FULL if imm != 0 else np.uint32(0)
    else:
        return False
    preds[g, d] = (preds[g, d] & ~mask) | (res & mask)
    return True


@inline_unit
def execute_warp_op(op, d, a, b, b_imm, immu, imm, g, mask, sm, cycle, icfg, prog, warps, blocks, scr):
    """Warp-wide operations over the active lanes (votes, ballot, shuffles), special registers
    and kernel parameters. Returns (known opcode, wrote a predicate)."""
    regs_u = warps.regs_u
    preds = warps.preds
    if op == isa.OP_WARPSYNC:  # its lanes have converged (the IPDOM stack): timing only (issue_instruction)
        return True, False
    if op == isa.OP_LDPARAM:
        pv = prog.params[imm]
        for lane in range(32):
            if (mask >> np.uint32(lane)) & np.uint32(1):
                regs_u[g, d, lane] = pv
        return True, False
    if op == isa.OP_VOTE_ANY or op == isa.OP_VOTE_ALL:
        v = preds[g, a] & mask
        t = (v != 0) if op == isa.OP_VOTE_ANY else (v == mask)
        preds[g, d] = (preds[g, d] & ~mask) | (mask if t else np.uint32(0))
        return True, True
    if op == isa.OP_BALLOT:
        v = preds[g, a] & mask
        for lane in range(32):
            if (mask >> np.uint32(lane)) & np.uint32(1):
                regs_u[g, d, lane] = v
        return True, False
    if op == isa.OP_SHFL_IDX or op == isa.OP_SHFL_UP or op == isa.OP_SHFL_DOWN or op == isa.OP_SHFL_XOR:
        src_vals = scr.lane_u
        for lane in range(32):
            src_vals[0, 0, lane] = regs_u[g, a, lane]
        for lane in range(32):
            if (mask >> np.uint32(lane)) & np.uint32(1):
                kk = np.int64(immu) if b_imm else np.int64(regs_u[g, b, lane])
                if op == isa.OP_SHFL_IDX:
                    src = kk & 31
                elif op == isa.OP_SHFL_UP:
                    src = lane - kk
                elif op == isa.OP_SHFL_DOWN:
                    src = lane + kk
                else:
                    src = lane ^ (kk & 31)
                if src < 0 or src > 31 or ((mask >> np.uint32(src)) & np.uint32(1)) == 0:
                    src = lane
                regs_u[g, d, lane] = src_vals[0, 0, src]
        return True, False
    if op == isa.OP_S2R:
        sr = imm
        bslot = warps.block[g]
        W = icfg[K.IC_MAX_WARPS]
        BPS = icfg[K.IC_BLOCKS_PER_SM]
        WPB = icfg[K.IC_WARPS_PER_BLOCK]
        TPB = icfg[K.IC_THREADS_PER_BLOCK]
        ctaid = blocks.ctaid[bslot]
        warp_in_block = (g % W) - (bslot % BPS) * WPB
        for lane in range(32):
            if (mask >> np.uint32(lane)) & np.uint32(1):
                if sr == isa.SR_LANEID:
                    v = lane
                elif sr == isa.SR_WARPID:
                    v = warp_in_block
                elif sr == isa.SR_TID:
                    v = warp_in_block * 32 + lane
                elif sr == isa.SR_NTID:
                    v = TPB
                elif sr == isa.SR_CTAID:
                    v = ctaid
                elif sr == isa.SR_NCTAID:
                    v = icfg[K.IC_N_BLOCKS]
                elif sr == isa.SR_LANEMASK_LT:
                    v = (1 << lane) - 1
                elif sr == isa.SR_SMID:
                    v = sm
                elif sr == isa.SR_CLOCK:
                    v = cycle & 0xFFFFFFFF
                else:
                    v = ctaid * TPB + warp_in_block * 32 + lane
                regs_u[g, d, lane] = np.uint32(v & 0xFFFFFFFF)
        return True, False
    return False, False


@inline_unit
def execute_alu(op, d, a, b, c, b_imm, immu, g, mask, warps, scr):
    """Lane-wise integer, float, conversion and special-function operations (and nop) for the
    lanes in mask. Operands are read from the registers (a, c; b or the immediate, staged in
    the scratch row that stands in for b's register), the result of all 32 lanes is staged
    (the destination may be a source) and written back to the active lanes. Returns False for
    an unknown opcode."""
    if op == isa.OP_NOP:
        return True
    ru = warps.regs_u
    rf = warps.regs_f
    lu = scr.lane_u  # (1, 4, 32): row 3 holds the result; lf is its float32 view
    lf = scr.lane_f
    bu, bf, bg, bi = operand_b(b_imm, immu, g, b, warps, scr)
    known = True
    if op <= isa.OP_SEL:
        if op == isa.OP_MOV:
            for lane in range(32):
                lu[0, 3, lane] = bu[bg, bi, lane]
        elif op == isa.OP_IADD:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] + bu[bg, bi, lane]
        elif op == isa.OP_ISUB:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] - bu[bg, bi, lane]
        elif op == isa.OP_IMUL:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] * bu[bg, bi, lane]
        elif op == isa.OP_IMAD:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] * bu[bg, bi, lane] + ru[g, c, lane]
        elif op == isa.OP_SHL:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] << (bu[bg, bi, lane] & np.uint32(31))
        elif op == isa.OP_SHR:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] >> (bu[bg, bi, lane] & np.uint32(31))
        elif op == isa.OP_SRA:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(np.int64(np.int32(ru[g, a, lane])) >> np.int64(bu[bg, bi, lane] & np.uint32(31)))
        elif op == isa.OP_AND:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] & bu[bg, bi, lane]
        elif op == isa.OP_OR:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] | bu[bg, bi, lane]
        elif op == isa.OP_XOR:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] ^ bu[bg, bi, lane]
        elif op == isa.OP_NOT:
            for lane in range(32):
                lu[0, 3, lane] = ~ru[g, a, lane]
        elif op == isa.OP_IMIN:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(min(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])))
        elif op == isa.OP_IMAX:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(max(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])))
        elif op == isa.OP_UMIN:
            for lane in range(32):
                lu[0, 3, lane] = min(ru[g, a, lane], bu[bg, bi, lane])
        elif op == isa.OP_UMAX:
            for lane in range(32):
                lu[0, 3, lane] = max(ru[g, a, lane], bu[bg, bi, lane])
        elif op == isa.OP_POPC:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(popcount32(ru[g, a, lane]))
        elif op == isa.OP_SEL:
            pm = warps.preds[g, c]
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] if (pm >> np.uint32(lane)) & np.uint32(1) else bu[bg, bi, lane]
        elif op == isa.OP_IMIN3:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(min(min(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])), np.int32(ru[g, c, lane])))
        elif op == isa.OP_IMAX3:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(max(max(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])), np.int32(ru[g, c, lane])))
        elif op == isa.OP_VMINMAX:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(max(min(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])), np.int32(ru[g, c, lane])))
        elif op == isa.OP_VMAXMIN:
            for lane in range(32):
                lu[0, 3, lane] = np.uint32(min(max(np.int32(ru[g, a, lane]), np.int32(bu[bg, bi, lane])), np.int32(ru[g, c, lane])))
        else:
            known = False
    elif op <= isa.OP_F2U:
        if op == isa.OP_FADD:
            for lane in range(32):
                lf[0, 3, lane] = rf[g, a, lane] + bf[bg, bi, lane]
        elif op == isa.OP_FSUB:
            for lane in range(32):
                lf[0, 3, lane] = rf[g, a, lane] - bf[bg, bi, lane]
        elif op == isa.OP_FMUL:
            for lane in range(32):
                lf[0, 3, lane] = rf[g, a, lane] * bf[bg, bi, lane]
        elif op == isa.OP_FFMA:
            # the float64 product of two float32 is exact; then one rounding of the sum to float32
            # (double rounding can differ from a true fma in rare ties; documented)
            for lane in range(32):
                lf[0, 3, lane] = np.float32(np.float64(rf[g, a, lane]) * np.float64(bf[bg, bi, lane]) + np.float64(rf[g, c, lane]))
        elif op == isa.OP_FMIN:
            for lane in range(32):
                x = rf[g, a, lane]
                y = bf[bg, bi, lane]
                lf[0, 3, lane] = y if x != x else (x if y != y else min(x, y))
        elif op == isa.OP_FMAX:
            for lane in range(32):
                x = rf[g, a, lane]
                y = bf[bg, bi, lane]
                lf[0, 3, lane] = y if x != x else (x if y != y else max(x, y))
        elif op == isa.OP_FABS:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] & np.uint32(0x7FFFFFFF)
        elif op == isa.OP_FNEG:
            for lane in range(32):
                lu[0, 3, lane] = ru[g, a, lane] ^ np.uint32(0x80000000)
        elif op == isa.OP_I2F:
            for lane in range(32):
                lf[0, 3, lane] = np.float32(np.int32(ru[g, a, lane]))
        elif op == isa.OP_U2F:
            for lane in range(32):
                lf[0, 3, lane] = np.float32(ru[g, a, lane])
        elif op == isa.OP_F2I:
            for lane in range(32):
                v = np.float64(rf[g, a, lane])
                if v != v:
                    lu[0, 3, lane] = np.uint32(0)
                else:
                    v = min(max(v, -2147483648.0), 2147483647.0)
                    lu[0, 3, lane] = np.uint32(np.int64(v) & 0xFFFFFFFF)
        elif op == isa.OP_F2U:
            for lane in range(32):
                v = np.float64(rf[g, a, lane])
                if v != v or v <= 0.0:
                    lu[0, 3, lane] = np.uint32(0)
                else:
                    lu[0, 3, lane] = np.uint32(np.int64(min(v, 4294967295.0)))
        else:
            known = False
    elif op == isa.OP_FRCP:
        for lane in range(32):
            x = rf[g, a, lane]
            if x != 0:
                lf[0, 3, lane] = np.float32(1.0) / x
            else:
                lf[0, 3, lane] = np.float32(np.inf) if ru[g, a, lane] == 0 else np.float32(-np.inf)
    elif op == isa.OP_FSQRT:
        for lane in range(32):
            x = rf[g, a, lane]
            lf[0, 3, lane] = np.float32(np.sqrt(np.float64(x))) if x >= 0 else np.float32(np.nan)
    elif op == isa.OP_FRSQ:
        for lane in range(32):
            x = rf[g, a, lane]
            lf[0, 3, lane] = np.float32(1.0 / np.sqrt(np.float64(x))) if x > 0 else (
                np.float32(np.inf) if x == 0 else np.float32(np.nan))
    else:
        known = False
    if not known:
        return False
    if mask == FULL:
        for lane in range(32):
            ru[g, d, lane] = lu[0, 3, lane]
    else:  # a blend, not a branch per lane (divergent masks would mispredict)
        for lane in range(32):
            keep = np.uint32(0) - ((mask >> np.uint32(lane)) & np.uint32(1))  # all ones on active lanes
            ru[g, d, lane] = np.uint32((lu[0, 3, lane] & keep) | (ru[g, d, lane] & ~keep))
    return True


# =====================================================================================================
# the SIMT reconvergence (IPDOM) stack: (pc, reconvergence pc, active mask) per entry
# =====================================================================================================
@inline_unit
def simt_branch(g, top, pc, mask, emask, target, R, depth, warps):
    """bra: guarded lanes (emask) go to target, the others fall through; a divergent branch
    pushes the two paths, both reconverging at R. Returns (next pc, -1: the stack moved;
    diverged; overflow)."""
    st_pc = warps.st_pc
    st_rpc = warps.st_rpc
    st_mask = warps.st_mask
    taken = emask
    not_taken = mask & ~emask
    if taken == 0:
        return pc + 1, False, False
    if not_taken == 0:
        return target, False, False
    if st_rpc[g, top] == R:
        # this entry already reconverges at R: split it in place
        if target == R:
            st_mask[g, top] = not_taken
            return pc + 1, True, False
        if pc + 1 == R:
            st_mask[g, top] = taken
            return target, True, False
        if top + 1 >= depth:
            return pc + 1, True, True
        st_mask[g, top] = not_taken
        st_pc[g, top] = pc + 1
        st_pc[g, top + 1] = target
        st_rpc[g, top + 1] = R
        st_mask[g, top + 1] = taken
        warps.st_top[g] = top + 2
        return -1, True, False
    n_push = (1 if pc + 1 != R else 0) + (1 if target != R else 0)
    if top + n_push >= depth:
        return pc + 1, True, True
    st_pc[g, top] = R  # this entry now waits at the reconvergence point
    t2 = top
    if pc + 1 != R:
        t2 += 1
        st_pc[g, t2] = pc + 1
        st_rpc[g, t2] = R
        st_mask[g, t2] = not_taken
    if target != R:
        t2 += 1
        st_pc[g, t2] = target
        st_rpc[g, t2] = R
        st_mask[g, t2] = taken
    warps.st_top[g] = t2 + 1
    return -1, True, False


@inline_unit
def simt_ssy(g, top, pc, mask, target, depth, warps):
    """ssy: the current entry waits at the loop's synchronization point `target`; the lanes go on
    in a new entry that reconverges there. Returns False on overflow."""
    if top + 1 >= depth:
        return False
    warps.st_pc[g, top] = target
    warps.st_pc[g, top + 1] = pc + 1
    warps.st_rpc[g, top + 1] = target
    warps.st_mask[g, top + 1] = mask
    warps.st_top[g] = top + 2
    return True


@inline_unit
def simt_brk_cont(g, top, pc, target, lanes, warps):
    """brk/cont: take `lanes` out of every entry above the nearest entry waiting at `target`
    (the loop's ssy or continue point). Returns False if no such entry exists."""
    st_pc = warps.st_pc
    st_mask = warps.st_mask
    st_pc[g, top] = pc + 1
    for e in range(top - 1, -1, -1):
        if st_pc[g, e] == target:
            for e2 in range(e + 1, top + 1):
                st_mask[g, e2] &= ~lanes
            return True
    return False


@inline_unit
def simt_exit(g, top, lanes, warps):
    """exit: the lanes leave every stack entry."""
    for e in range(top + 1):
        warps.st_mask[g, e] &= ~lanes


@inline_unit
def simt_pop(g, next_pc, warps):
    """Advance the pc of the top entry (unless the stack was rewritten) and pop entries that
    reached their reconvergence point or have no lanes left. Returns the new stack depth."""
    st_pc = warps.st_pc
    st_rpc = warps.st_rpc
    st_mask = warps.st_mask
    if next_pc >= 0:
        st_pc[g, warps.st_top[g] - 1] = next_pc
    t = warps.st_top[g]
    while t > 0 and (st_mask[g, t - 1] == 0 or st_pc[g, t - 1] == st_rpc[g, t - 1]):
        t -= 1
    warps.st_top[g] = t
    return t


# =====================================================================================================
# scoreboard
# =====================================================================================================
@inline_unit
def scoreboard_ready(g, npc, prog, warps):
    """Earliest cycle the registers and predicates instruction npc reads or writes are ready, and
    whether the latest of them waits on memory. Each of those registers' rows is prefetched into the
    host's caches on the way: by the time the warp issues npc the other schedulers' visits have
    evicted them (a hint, no value changes)."""
    dep_regs = prog.dep_regs
    dep_preds = prog.dep_preds
    reg_ready = warps.reg_ready
    reg_mem = warps.reg_mem
    pred_ready = warps.pred_ready
    t_dep = np.int64(0)
    wait_mem = 0
    for k2 in range(dep_regs.shape[1]):
        r = dep_regs[npc, k2]
        if r < 0:
            break
        prefetch_row(warps.regs_u, g, r)
        if reg_ready[g, r] > t_dep:
            t_dep = reg_ready[g, r]
            wait_mem = reg_mem[g, r]
    for k2 in range(dep_preds.shape[1]):
        p = dep_preds[npc, k2]
        if p < 0:
            break
        if pred_ready[g, p] > t_dep:
            t_dep = pred_ready[g, p]
            wait_mem = 0
    return t_dep, wait_mem


# =====================================================================================================
# issue: one instruction of warp g
# =====================================================================================================
@inline_unit
def issue_instruction(g, top, pc, kind, sm, s, q, cycle, n_issue_this, sample, timing, stamp, prog, icfg, fcfg,
                      warps, blocks, sch, ms, ctrs, scr):
    """Count, time and execute the instruction at warp g's pc (its SIMT-stack entry top, of kind
    Prog.op_kind[pc]: the caller has read them). Returns (next pc or -1 when the SIMT stack was
    rewritten, the cycles until this warp may issue again at the earliest, the instruction's kind,
    ok). On a fault ctrs.err is set and ok is False."""
    code = prog.code
    ctr = ctrs.ctr
    err = ctrs.err
    op = code[pc, isa.F_OP]
    region = code[pc, isa.F_REGION]
    if n_issue_this == 0:
        if sample:
            sch.vec[q, region, WS_NOT_SELECTED] -= 1
            sch.vec[q, region, WS_SELECTED] += 1
    else:
        ctrs.gctr[G_DUAL_ISSUES] += 1
    mask = warps.st_mask[g, top]
    emask = mask
    guard = code[pc, isa.F_GUARD]
    if guard >= 0:
        pm = warps.preds[g, guard]
        if code[pc, isa.F_GNEG] != 0:
            pm = ~pm
        emask = mask & pm
    nact = popcount32(mask)
    ctr[region, C_WARP_INSTS] += 1
    ctr[region, C_THREAD_INSTS] += nact
    ctr[region, C_PRED_ON_THREAD_INSTS] += popcount32(emask)
    ctr[region, C_ISSUE_SLOTS] += 1
    ctrs.hist[region, nact] += 1
    ctrs.pc_ctr[pc, 0] += 1  # per-instruction profile (warp and thread executions)
    ctrs.pc_ctr[pc, 1] += nact
    if timing:
        # ... and the warp's cycles at this pc: from its previous issue (or its launch) to this one,
        # what ncu's per-instruction warp-state samples estimate (every reason together)
        ctrs.pc_ctr[pc, 2] += cycle - warps.last_issue[g]
        warps.last_issue[g] = cycle
    if ctrs.warp_ctr.shape[0] > 0:  # per-warp profile (keep_per_warp)
        WPB = icfg[K.IC_WARPS_PER_BLOCK]
        gw = blocks.ctaid[warps.block[g]] * WPB + (g % icfg[K.IC_MAX_WARPS]) % WPB
        if gw < ctrs.warp_ctr.shape[0]:
            ctrs.warp_ctr[gw, 0] += 1
            ctrs.warp_ctr[gw, 1] += nact
    u = prog.op_unit[pc]
    unit_free = sch.unit_free
    unit_free[sm, s, u] = max(unit_free[sm, s, u], np.float64(cycle)) + fcfg[K.FC_II_ALU + u]
    next_pc = pc + 1
    issue_lat = 1.0
    d = code[pc, isa.F_D]
    target = code[pc, isa.F_TARGET]
    if kind == isa.KIND_CTRL:
        # -------- control flow: the SIMT stack --------
        depth = icfg[K.IC_STACK_DEPTH]
        bra_lat = 0.0
        if op == isa.OP_BRA:
            ctr[region, C_BRANCHES] += 1
            next_pc, diverged, overflow = simt_branch(g, top, pc, mask, emask, target, code[pc, isa.F_RECONV],
                                                      depth, warps)
            if diverged:
                ctr[region, C_DIVERGENT_BRANCHES] += 1
                bra_lat = fcfg[K.FC_LAT_DIVERGE]
            elif next_pc != pc + 1:  # every active lane jumps
                bra_lat = fcfg[K.FC_LAT_TAKEN]
            if overflow:
                _set_error(err, E_STACK_OVERFLOW, pc, g, -1, 0, cycle, warps.block[g], depth)
                return next_pc, issue_lat, kind, False
        elif op == isa.OP_SSY:
            if not simt_ssy(g, top, pc, mask, target, depth, warps):
                _set_error(err, E_STACK_OVERFLOW, pc, g, -1, 0, cycle, warps.block[g], depth)
                return next_pc, issue_lat, kind, False
            next_pc = -1
        elif op == isa.OP_BRK or op == isa.OP_CONT:
            if emask != 0:
                if not simt_brk_cont(g, top, pc, target, emask, warps):
                    _set_error(err, E_BRK_NO_LOOP, pc, g, -1, 0, cycle, warps.block[g], target)
                    return next_pc, issue_lat, kind, False
                next_pc = -1
        elif op == isa.OP_EXIT:
            simt_exit(g, top, emask, warps)
        elif op == isa.OP_BAR:
            warps.state[g] = W_BARRIER
            blocks.bar[warps.block[g]] += 1
            if warps.inner[g] != 0:  # a waiting warp leaves the two-level active set
                warps.inner[g] = 0
                sch.inner_count[sm, s] -= 1
        else:
            _set_error(err, E_BAD_OPCODE, pc, g, -1, 0, cycle, warps.block[g], op)
            return next_pc, issue_lat, kind, False
        issue_lat = max(fcfg[K.FC_LAT_CTRL], bra_lat)
        if op == isa.OP_BAR:
            issue_lat = max(issue_lat, fcfg[K.FC_BAR_LAT])
        return next_pc, issue_lat, kind, True
    if kind == isa.KIND_MEM:
        # -------- memory --------
        mod = code[pc, isa.F_MOD]
        memory_op(op, mod, d, code[pc, isa.F_A], code[pc, isa.F_B], code[pc, isa.F_C], code[pc, isa.F_IMM], g, sm, s,
                  emask, cycle, icfg, fcfg, ms, warps, scr, ctrs, stamp)
        if err[0] != E_OK:
            err[1] = pc
            return next_pc, issue_lat, kind, False
        if emask != 0:
            mem_out = scr.mem_out
            n_tr = np.int64(mem_out[1])
            replays = np.int64(mem_out[3])
            if op < isa.OP_ST_FIRST:
                ctr[region, C_LOAD_REQUESTS] += 1
            elif op < isa.OP_ATOM_FIRST:
                ctr[region, C_STORE_REQUESTS] += 1
            else:
                ctr[region, C_ATOMIC_REQUESTS] += 1
            if (mod & 15) == isa.SPACE_SHARED:
                ctr[region, C_SHARED_REPLAYS] += replays
                ctr[region, C_SHARED_REQUESTS] += 1
            else:
                ctr[region, C_MEM_REQUESTS] += 1  # global, local and read-only
                ctr[region, C_MEM_TRANSACTIONS] += n_tr
                ctr[region, C_MEM_SECTORS] += np.int64(mem_out[2])
            if replays > 0:
                ctr[region, C_REPLAYS] += replays
                ctr[region, C_ISSUE_SLOTS] += replays
                sch.busy[sm, s] = cycle + np.int64((1 + replays) * max(1.0, fcfg[K.FC_ISSUE_INTERVAL]))
            if timing:
                unit_free[sm, s, u] = max(unit_free[sm, s, u], np.float64(cycle) + n_tr)
            t_done = mem_out[0]
            ctrs.loop_f[LF_LAST_COMPLETION] = max(ctrs.loop_f[LF_LAST_COMPLETION], t_done)
            if op < isa.OP_ST_FIRST or op >= isa.OP_ATOM_FIRST:
                width = 1 if op >= isa.OP_ATOM_FIRST else (mod >> 4) & 15
                ready_at = np.int64(np.ceil(t_done))
                for k2 in range(width):
                    warps.reg_ready[g, d + k2] = ready_at
                    warps.reg_mem[g, d + k2] = 1
                if icfg[K.IC_POLICY] == POLICY_TWO_LEVEL and warps.inner[g] != 0 and \
                        (mod & 15) != isa.SPACE_SHARED:
                    warps.inner[g] = 0  # long-latency op: leave the active set
                    sch.inner_count[sm, s] -= 1
        return next_pc, issue_lat, kind, True
    # -------- ALU / SFU / compare / warp ops --------
    if emask != 0:
        a = code[pc, isa.F_A]
        b = code[pc, isa.F_B]
        b_imm = (code[pc, isa.F_FLAGS] & isa.FLAG_B_IMM) != 0
        imm = code[pc, isa.F_IMM]
        immu = np.uint32(imm & 0xFFFFFFFF)
        wrote_pred = False
        if kind == isa.KIND_ALU:
            known = execute_alu(op, d, a, b, code[pc, isa.F_C], b_imm, immu, g, emask, warps, scr)
        elif kind == isa.KIND_PRED:
            known = execute_predicate(op, d, a, b, code[pc, isa.F_MOD], b_imm, immu, imm, g, emask, warps, scr)
            wrote_pred = True
        elif kind == isa.KIND_WARP:
            known, wrote_pred = execute_warp_op(op, d, a, b, b_imm, immu, imm, g, emask, sm, cycle, icfg, prog,
                                                warps, blocks, scr)
        else:
            known = False
        if not known:
            _set_error(err, E_BAD_OPCODE, pc, g, -1, 0, cycle, warps.block[g], op)
            return next_pc, issue_lat, kind, False
        lat_class = prog.op_lat[pc]
        if lat_class == isa.LAT_ALU:
            lat = fcfg[K.FC_LAT_ALU]
        elif lat_class == isa.LAT_CONST:
            lat = fcfg[K.FC_LAT_CONST]
        elif lat_class == isa.LAT_MUL:
            lat = fcfg[K.FC_LAT_MUL]
        elif lat_class == isa.LAT_SYNC:  # warpsync writes nothing: the warp's next issue waits instead
            issue_lat = fcfg[K.FC_LAT_SYNC]
            return next_pc, issue_lat, kind, True
        else:
            lat = fcfg[K.FC_LAT_SFU]
        ready_at = cycle + np.int64(lat)
        if wrote_pred:
            warps.pred_ready[g, d] = ready_at
        elif op != isa.OP_NOP:
            warps.reg_ready[g, d] = ready_at
            warps.reg_mem[g, d] = 0
        if op != isa.OP_NOP:
            ctrs.loop_f[LF_LAST_COMPLETION] = max(ctrs.loop_f[LF_LAST_COMPLETION], np.float64(ready_at))
    elif kind != isa.KIND_ALU and kind != isa.KIND_PRED and kind != isa.KIND_WARP:
        _set_error(err, E_BAD_OPCODE, pc, g, -1, 0, cycle, warps.block[g], op)
        return next_pc, issue_lat, kind, False
    return next_pc, issue_lat, kind, True


@inline_unit
def retire_warp(g, sm, q, cycle, prog, icfg, warps, blocks, sch, ctrs, loop):
    """The warp has no lanes left: free its slot; when its block is done, launch the next block
    of the grid into the block slot."""
    warps.state[g] = W_FREE
    k_free = (g - sm * icfg[K.IC_MAX_WARPS]) // icfg[K.IC_N_SCHED]  # its index within scheduler q
    sch.elig[q, k_free] = INF_CYCLE
    sch.next_op[q, k_free] = 0  # a free slot (W_FREE)
    n_order = sch.age_count[q]
    i = 0
    while sch.age_order[q, i] != k_free:
        i += 1
    for i2 in range(i, n_order - 1):
        sch.age_order[q, i2] = sch.age_order[q, i2 + 1]
    sch.age_count[q] = n_order - 1
    ctrs.gctr[G_RESIDENT_WARP_CYCLES] += cycle + 1
    sch.sample_at[q] = min(sch.sample_at[q], cycle + 1)  # residency changed: resample
    sch.sm_live[sm] -= 1
    if warps.inner[g] != 0:
        warps.inner[g] = 0
        sch.inner_count[sm, q % icfg[K.IC_N_SCHED]] -= 1
    bslot = warps.block[g]
    blocks.live[bslot] -= 1
    if blocks.live[bslot] == 0:
        loop[LS_BLOCKS_DONE] += 1
        blocks.state[bslot] = 0
        if loop[LS_NEXT_BLOCK] < icfg[K.IC_N_BLOCKS]:
            loop[LS_AGE] = launch_block(sm, bslot % icfg[K.IC_BLOCKS_PER_SM], loop[LS_NEXT_BLOCK], cycle + 1, prog,
                                        icfg, warps, blocks, sch, ctrs.gctr, loop[LS_AGE])
            sch.sm_live[sm] += icfg[K.IC_WARPS_PER_BLOCK]
            loop[LS_NEXT_BLOCK] += 1
            wake_sm(sm, cycle, icfg[K.IC_N_SCHED], sch)


# =====================================================================================================
# the launch
# =====================================================================================================
@unit
def simulate(prog, icfg, fcfg, warps, blocks, sch, ms, ctrs, scr):
    """The jitted entry of a launch: run (or resume) it. Returns RUN_DONE, RUN_ERROR (ctrs.err
    says what) or RUN_PAUSED after icfg[IC_PAUSE_STEPS] scheduler visits (call again to go on)."""
    n_sm = icfg[K.IC_N_SM]
    NS = icfg[K.IC_N_SCHED]
    BPS = icfg[K.IC_BLOCKS_PER_SM]
    WPB = icfg[K.IC_WARPS_PER_BLOCK]
    NB = icfg[K.IC_N_BLOCKS]
    timing = icfg[K.IC_TIMING] != 0
    dual = icfg[K.IC_DUAL_ISSUE] != 0
    n_code = prog.code.shape[0]
    issue_interval = max(1.0, fcfg[K.FC_ISSUE_INTERVAL])
    branch_delay = np.int64(fcfg[K.FC_BRANCH_DELAY])
    sample_interval = max(np.int64(1), icfg[K.IC_SAMPLE_INTERVAL])
    pause_visits = icfg[K.IC_PAUSE_STEPS]
    code = prog.code
    op_unit = prog.op_unit
    op_kind = prog.op_kind
    can_miss = prog.can_miss
    w_state = warps.state
    st_pc = warps.st_pc
    st_top = warps.st_top
    q_next = sch.next
    q_sample_at = sch.sample_at
    sm_next = sch.sm_next
    sched_busy = sch.busy
    unit_free = sch.unit_free
    stall = ctrs.stall
    sched_stall = ctrs.sched_stall
    gctr = ctrs.gctr
    err = ctrs.err
    loop = ctrs.loop
    vec = sch.vec
    scan_region = scr.scan_region
    scan_reason = scr.scan_reason
    n_q = n_sm * NS
    if loop[LS_STARTED] == 0:
        loop[LS_STARTED] = 1
        for j in range(BPS):
            for sm in range(n_sm):
                if loop[LS_NEXT_BLOCK] < NB:
                    loop[LS_AGE] = launch_block(sm, j, loop[LS_NEXT_BLOCK], 0, prog, icfg, warps, blocks, sch,
                                                gctr, loop[LS_AGE])
                    sch.sm_live[sm] += WPB
                    loop[LS_NEXT_BLOCK] += 1
    cycle = loop[LS_CYCLE]
    visits = 0
    # A scheduler's warps change state only through its own events (memory timing is resolved at
    # issue) or a barrier release / block launch on its SM (which wakes it), so a scheduler is
    # visited only when it issued last cycle, one of its events is due or (timing) its next warp-state
    # sample is (q_next). A sample's counts hold until the next sample and are flushed lazily,
    # weighted by the gap.
    while loop[LS_BLOCKS_DONE] < NB:
        for sm in range(n_sm):
            if sm_next[sm] > cycle:
                continue
            for s in range(NS):
                q = sm * NS + s
                if q_next[q] > cycle:
                    continue
                visits += 1
                credit_wait(q, cycle, sch, sched_stall)
                # warp states are sampled (every sample_interval cycles, weighted by the time to
                # the next sample, like ncu's sampling); between samples a scan may stop early
                sample = timing and cycle >= q_sample_at[q]
                if sample:
                    flush_samples(q, cycle, sch, stall)
                    q_sample_at[q] = cycle + sample_interval
                best, best_k, any_active, closest, next_ev, n_scan = select_warp(
                    q, sm, s, cycle, sample, timing, prog, icfg, warps, sch, ms, scr)
                if timing and not sample and best < 0 and n_scan > 0 and next_ev >= INF_CYCLE:
                    # nothing of this scheduler changes before an SM-wide wake (which resamples):
                    # this scan is its warps' state until then
                    flush_samples(q, cycle, sch, stall)
                    q_sample_at[q] = cycle + sample_interval
                    sample = True
                if sample:
                    for e in range(n_scan):
                        vec[q, scan_region[e], scan_reason[e]] += 1
                if best < 0:
                    if not any_active:
                        sch.wait_reason[q] = SS_IDLE
                    elif closest == SS_IDLE:
                        sch.wait_reason[q] = WS_NOT_SELECTED  # ready warps exist but none may issue (two-level)
                    else:
                        sch.wait_reason[q] = closest
                    sch.wait_since[q] = cycle
                    # a stalled scheduler is woken for its next sample too: samples fall on a grid of
                    # sample_interval cycles whatever the schedulers do, so that no state is over-weighted
                    # (sampling at the visits that issue nothing over-weighted stalls ~10x against issue)
                    q_next[q] = min(next_ev, q_sample_at[q]) if timing and next_ev < INF_CYCLE else next_ev
                    continue
                # ---------------- issue (and maybe dual-issue) from warp `best` ----------------
                g = best
                sch.last[sm, s] = best_k
                n_issue_this = 0
                while True:
                    top = st_top[g] - 1
                    pc = st_pc[g, top]
                    kind = op_kind[pc]
                    if kind == isa.KIND_MEM:
                        loop[LS_STAMP] += 1
                    next_pc, issue_lat, kind, ok = issue_instruction(
                        g, top, pc, kind, sm, s, q, cycle, n_issue_this, sample, timing, loop[LS_STAMP], prog, icfg,
                        fcfg, warps, blocks, sch, ms, ctrs, scr)
                    if not ok:
                        break
                    n_issue_this += 1
                    loop[LS_LAST_ISSUE] = cycle
                    # -------- advance pc and pop reconverged / empty entries --------
                    t = simt_pop(g, next_pc, warps)
                    bslot = warps.block[g]
                    finished = t == 0
                    if finished:
                        retire_warp(g, sm, q, cycle, prog, icfg, warps, blocks, sch, ctrs, loop)
                    if blocks.state[bslot] != 0 and blocks.bar[bslot] > 0 and blocks.bar[bslot] >= blocks.live[bslot]:
                        release_barrier(sm, bslot, cycle, icfg, fcfg, warps, blocks, sch)
                    if finished:
                        break
                    # -------- scoreboard: when can the next instruction issue? --------
                    npc = st_pc[g, st_top[g] - 1]
                    if npc < 0 or npc >= n_code:
                        _set_error(err, E_PC_RANGE, npc, g, -1, 0, cycle, warps.block[g], n_code)
                        break
                    t_dep, wait_mem = scoreboard_ready(g, npc, prog, warps)
                    earliest = cycle + np.int64(issue_lat)
                    if branch_delay > 0 and code[npc, isa.F_OP] == isa.OP_BRA and code[npc, isa.F_GUARD] >= 0:
                        earliest = max(earliest, cycle + branch_delay)  # the compiler's wait before a branch
                    if earliest > t_dep:
                        wait_mem = 0
                    if w_state[g] == W_BARRIER:  # keep the operand wait for after the release
                        warps.ready[g] = max(warps.ready[g], t_dep, earliest)
                    else:
                        warps.ready[g] = max(t_dep, earliest)
                    warps.wait[g] = wait_mem
                    sch.elig[q, best_k] = warps.ready[g] if w_state[g] == W_ACTIVE else INF_CYCLE
                    sch.next_op[q, best_k] = next_op_code(npc, prog, w_state[g], wait_mem)
                    if w_state[g] != W_ACTIVE:
                        break
                    # dual issue: a second independent, non-control instruction in the same issue
                    # slot. The unit may take it if it frees within the slot: a 24-lane unit
                    # behind a 2-cycle slot (GT540M) takes 1.5 warps per slot.
                    nkind = op_kind[npc]
                    if dual and n_issue_this == 1 and kind != isa.KIND_CTRL and t_dep <= cycle and issue_lat <= 1.0 and \
                            nkind != isa.KIND_CTRL and sched_busy[sm, s] <= cycle and \
                            unit_free[sm, s, op_unit[npc]] < cycle + issue_interval and \
                            not (nkind == isa.KIND_MEM and kind == isa.KIND_MEM) and \
                            not (timing and can_miss[npc] != 0 and mshr_full(ms, sch, sm, cycle)):
                        continue
                    break
                if err[0] != E_OK:
                    break
                slot_end = cycle + np.int64(issue_interval)
                sched_busy[sm, s] = max(sched_busy[sm, s], slot_end)
                sched_stall[SS_ISSUED] += slot_end - cycle  # the issue slot is the scheduler's interval
                gctr[G_ISSUE_CYCLES] += 1
                if sched_busy[sm, s] > slot_end:  # replays keep the scheduler busy
                    sch.wait_reason[q] = WS_REPLAY
                    sch.wait_since[q] = slot_end
                # visit again when the issue slot ends (during replays: to sample warps waiting on them)
                q_next[q] = slot_end
            if err[0] != E_OK:
                break
            t_sm = INF_CYCLE
            for s in range(NS):
                t_sm = min(t_sm, q_next[sm * NS + s])
            sm_next[sm] = t_sm
        if err[0] != E_OK:
            err[5] = cycle
            break
        # -------- advance time to the next SM event --------
        if loop[LS_BLOCKS_DONE] >= NB:
            cycle += 1
            break
        nxt = INF_CYCLE
        for sm in range(n_sm):
            nxt = min(nxt, sm_next[sm])
        if nxt >= INF_CYCLE:
            _set_error(err, E_DEADLOCK, -1, -1, -1, 0, cycle, -1, 0)
            break
        nxt = max(nxt, cycle + 1)
        gctr[G_SKIPPED_CYCLES] += nxt - cycle - 1
        gctr[G_STEPS] += 1
        cycle = nxt
        if cycle > icfg[K.IC_MAX_CYCLES]:
            _set_error(err, E_MAX_CYCLES, -1, -1, -1, 0, cycle, -1, icfg[K.IC_MAX_CYCLES])
            break
        if cycle - loop[LS_LAST_ISSUE] > icfg[K.IC_NO_PROGRESS]:
            _set_error(err, E_NO_PROGRESS, -1, -1, -1, 0, cycle, -1, icfg[K.IC_NO_PROGRESS])
            break
        if pause_visits > 0 and visits >= pause_visits:
            loop[LS_CYCLE] = cycle
            return RUN_PAUSED  # state is consistent between cycles: the caller resumes
    loop[LS_CYCLE] = cycle
    for q in range(n_q):
        flush_samples(q, cycle, sch, stall)
        credit_wait(q, cycle, sch, sched_stall)
    last_completion = ctrs.loop_f[LF_LAST_COMPLETION]
    gctr[G_CYCLES] = max(cycle, np.int64(np.ceil(last_completion)))
    if err[0] == E_OK:  # schedulers idle while the last memory operations drain
        sched_stall[SS_IDLE] += (gctr[G_CYCLES] - cycle) * n_q
    gctr[G_LAST_ISSUE] = loop[LS_LAST_ISSUE]
    gctr[G_LAST_COMPLETION] = np.int64(np.ceil(last_completion))
    gctr[G_BLOCKS_DONE] = loop[LS_BLOCKS_DONE]
    loop[LS_DONE] = 1
    return RUN_ERROR if err[0] != E_OK else RUN_DONE
