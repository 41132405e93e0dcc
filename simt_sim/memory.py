"""The memory system: the functional effect of every load, store and atomic, the coalescer,
the per-SM cache levels (L1 and the read-only / texture path), the banked L2, DRAM channels with
queueing, MSHRs, shared-memory banks, and the device-memory checks (heap bounds and, like
compute-sanitizer's memcheck, the bounds of each allocation).

Timing is resolved at issue: a warp memory instruction's transactions are walked through the
hierarchy in issue order and each gets a completion time (core cycles, float64). Bandwidth is
modelled by per-resource "free at" times: a request's service starts at max(arrival, free) and
holds the resource for bytes / bandwidth, so saturation shows up as queueing delay.

The hierarchy is data: `MemSys.caches` is a tuple of `Cache` records indexed by level id
(state.LEVEL_*), and `front_level[space]` (icfg) names the per-SM level that a memory space's
loads go through (-1: straight to L2 in 32-B sectors). Each level's line size and hit latency are
entries of the packed configuration. Cache arrays are (instances, sets, ways): tag (line number,
-1 invalid), lru (stamp of last use), ready (fill completion time: a hit on a line still in flight
waits for it), dirty (0/1).
"""
from __future__ import annotations

import numpy as np

from . import isa
from .bits import popcount32
from .jit import inline_unit, unit
from . import knobs as K
from .state import LEVEL_L2, Cache, new_cache  # noqa: F401  (new_cache re-exported for tests/device)

# counters in mem_ctr (int64); names in stats.MEM_COUNTER_NAMES
MC_L1_ACCESS, MC_L1_HIT, MC_L1_MISS, MC_RO_ACCESS, MC_RO_HIT, MC_RO_MISS = 0, 1, 2, 3, 4, 5
MC_L2_ACCESS, MC_L2_HIT, MC_L2_MISS, MC_L2_WRITEBACK, MC_DRAM_READ_BYTES, MC_DRAM_WRITE_BYTES = 6, 7, 8, 9, 10, 11
MC_MSHR_STALL_EVENTS, MC_ATOMICS, MC_ATOMIC_CONFLICTS, MC_SHARED_REQUESTS, MC_SHARED_BANK_CONFLICTS = 12, 13, 14, 15, 16
MC_L1_WRITEBACK, MC_L1_EVICT_ON_WRITE, MC_MSHR_MERGES, MC_L1_TAG_LOOKUPS, MC_L1_DATA_WAVEFRONTS = 17, 18, 19, 20, 21
N_MEM_COUNTERS = 22
# float accumulators in mem_fctr
MF_DRAM_BUSY, MF_L2_BUSY, MF_MSHR_WAIT, MF_L1_TAG_WAIT, MF_L1_STAGE_BUSY, MF_L1_DATA_BUSY, MF_L1_DATA_WAIT = range(7)
MF_SCHED_LOAD_DELAY = 7
N_MEM_FCOUNTERS = 8
SCHED_LOAD_SLOTS = 16  # a scheduler's loads in flight that l1_sched_load_latency counts
# access counters of each per-SM level: (accesses, hits, misses)
LEVEL_COUNTERS = ((MC_L1_ACCESS, MC_L1_HIT, MC_L1_MISS), (MC_RO_ACCESS, MC_RO_HIT, MC_RO_MISS))
assert all(LEVEL_COUNTERS[k] == (3 * k, 3 * k + 1, 3 * k + 2) for k in range(2))


# ---- one cache level -------------------------------------------------------------------------
@inline_unit
def cache_find(c, inst, s, line):
    """The way of set s holding `line`, or -1. Every way is compared (no early exit: the hit way
    is random, so an exiting loop mispredicts; this is a min-reduction over the ways)."""
    tag = c.tag
    n_ways = tag.shape[2]
    k = n_ways
    for w in range(n_ways):
        k = min(k, w if tag[inst, s, w] == line else n_ways)
    return k if k < n_ways else -1


@inline_unit
def cache_victim(c, inst, s):
    """Invalid way first, else least recently used."""
    tag = c.tag
    lru = c.lru
    best = 0
    for w in range(tag.shape[2]):
        if tag[inst, s, w] < 0:
            return w
        if lru[inst, s, w] < lru[inst, s, best]:
            best = w
    return best


@inline_unit
def cache_invalidate(c, inst, line):
    """Drop `line` from instance `inst` if present (write-evict, atomics bypassing the level);
    returns True if it was there."""
    s = line % c.tag.shape[1]
    w = cache_find(c, inst, s, line)
    if w >= 0:
        c.tag[inst, s, w] = -1
        return True
    return False


# ---- DRAM and L2 ---------------------------------------------------------------------------------
@unit
def dram_access(dram_free, line_addr, nbytes, t_arrive, interleave, bytes_per_cycle, latency, mem_fctr):
    """One DRAM burst of nbytes starting at line_addr; returns its completion time."""
    ch = (line_addr // interleave) % dram_free.shape[0]
    service = nbytes / bytes_per_cycle
    start = max(t_arrive, dram_free[ch])
    dram_free[ch] = start + service
    mem_fctr[MF_DRAM_BUSY] += service
    return start + service + latency


@unit
def l2_access(l2, l2_bank_free, dram_free, addr, nbytes, is_write, fetch, t_arrive, stamp, l2_line, l2_hit_lat,
              l2_service, dram_interleave, dram_bpc, dram_lat, mem_ctr, mem_fctr):
    """Access nbytes at addr (within the requester's line) in the banked L2 (a Cache record whose
    instances are banks); write-back, write-allocate. A miss reads the line from DRAM only if
    `fetch` (plain stores do not fetch; atomics do). l2_service: bank cycles (core clock) per byte
    moved, at least one 32-B sector per access. Returns the completion time."""
    tag = l2.tag
    lru = l2.lru
    ready = l2.ready
    dirty = l2.dirty
    n_banks = tag.shape[0]
    sets = tag.shape[1]
    done = t_arrive
    first = addr // l2_line
    last = (addr + nbytes - 1) // l2_line
    for line in range(first, last + 1):
        bank = line % n_banks
        s = (line // n_banks) % sets
        # the bank is busy for the bytes this access moves in this line (at least one sector)
        lo = max(addr, line * l2_line)
        hi = min(addr + nbytes, (line + 1) * l2_line)
        service = max(hi - lo, 32) * l2_service
        start = max(t_arrive, l2_bank_free[bank])
        l2_bank_free[bank] = start + service
        mem_fctr[MF_L2_BUSY] += service
        mem_ctr[MC_L2_ACCESS] += 1
        w = cache_find(l2, bank, s, line)
        if w >= 0:
            mem_ctr[MC_L2_HIT] += 1
            t = max(start + l2_hit_lat, ready[bank, s, w])
        else:
            mem_ctr[MC_L2_MISS] += 1
            w = cache_victim(l2, bank, s)
            if tag[bank, s, w] >= 0 and dirty[bank, s, w]:
                mem_ctr[MC_L2_WRITEBACK] += 1
                mem_ctr[MC_DRAM_WRITE_BYTES] += l2_line
                dram_access(dram_free, tag[bank, s, w] * l2_line, l2_line, start, dram_interleave, dram_bpc,
                            dram_lat, mem_fctr)
            if not fetch:
                t = start + l2_hit_lat
            else:
                mem_ctr[MC_DRAM_READ_BYTES] += l2_line
                t = dram_access(dram_free, line * l2_line, l2_line, start, dram_interleave, dram_bpc, dram_lat,
                                mem_fctr) + l2_hit_lat
            tag[bank, s, w] = line
            dirty[bank, s, w] = 0
            ready[bank, s, w] = t
        if is_write:
            dirty[bank, s, w] = 1
        lru[bank, s, w] = stamp
        done = max(done, t)
    return done


@inline_unit
def l2_request(ms, addr, nbytes, is_write, fetch, t_arrive, stamp, icfg, fcfg, mem_ctr, mem_fctr, extra_service):
    """l2_access with the launch's L2/DRAM parameters (extra_service: atomics' ALU time per byte)."""
    return l2_access(ms.caches[LEVEL_L2], ms.l2_bank_free, ms.dram_free, addr, nbytes, is_write, fetch, t_arrive,
                     stamp, icfg[K.IC_L2_LINE], fcfg[K.FC_L2_HIT], fcfg[K.FC_L2_SERVICE] + extra_service,
                     icfg[K.IC_DRAM_INTERLEAVE], fcfg[K.FC_DRAM_BPC], fcfg[K.FC_DRAM_LAT], mem_ctr, mem_fctr)


# ---- MSHRs -----------------------------------------------------------------------------------------
# Each SM's MSHRs are the free-at times of its entries, kept as a binary min-heap in mshr[sm, :]: a
# miss takes the entry that frees first (the root) and puts it back with its new free time (a
# sift-down), log2(n) steps instead of a scan of every entry (an H100 SM has 1024). Only the
# multiset of free times is observable (the earliest, and whether it has passed), so the heap
# gives the same timing as a scan for the minimum.
@inline_unit
def mshr_acquire(mshr, sm, now, mem_ctr, mem_fctr):
    """The start time of a miss at `now`: when the MSHR that frees first is free. The caller
    gives that entry its new free time with mshr_release_at."""
    start = max(now, mshr[sm, 0])
    if start > now:
        mem_ctr[MC_MSHR_STALL_EVENTS] += 1
        mem_fctr[MF_MSHR_WAIT] += start - now
    return start


@inline_unit
def mshr_release_at(mshr, sm, t):
    """The entry that frees first (the heap's root) is taken until t: replace it, sift down."""
    n = mshr.shape[1]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and mshr[sm, c + 1] < mshr[sm, c]:
            c += 1
        if mshr[sm, c] >= t:
            break
        mshr[sm, i] = mshr[sm, c]
        i = c
    mshr[sm, i] = t


@inline_unit
def mshr_all_busy(mshr, sm, now):
    """No MSHR of the SM is free at `now`."""
    return mshr[sm, 0] > now


@inline_unit
def mshr_next_free(mshr, sm):
    return mshr[sm, 0]


# ---- per-SM levels (L1, read-only) ----------------------------------------------------------------
@inline_unit
def front_load_line(ms, level, sm, line_addr, line_bytes, now, hit_lat, stamp, icfg, fcfg, mem_ctr, mem_fctr,
                    c_access, c_hit, c_miss):
    """Load one line through a per-SM cache level; a miss takes an MSHR and goes to L2; a dirty
    (local-memory) victim is written back. Returns the line's completion time."""
    c = ms.caches[level]
    ready = c.ready
    sets = c.tag.shape[1]
    line = line_addr // line_bytes
    s = line % sets
    mem_ctr[c_access] += 1
    w = cache_find(c, sm, s, line)
    if w >= 0:
        mem_ctr[c_hit] += 1
        c.lru[sm, s, w] = stamp
        if ready[sm, s, w] > now + hit_lat:
            mem_ctr[MC_MSHR_MERGES] += 1
        return max(now + hit_lat, ready[sm, s, w])
    mem_ctr[c_miss] += 1
    start = mshr_acquire(ms.mshr, sm, now, mem_ctr, mem_fctr)
    t = l2_request(ms, line * line_bytes, line_bytes, False, True, start, stamp, icfg, fcfg, mem_ctr, mem_fctr, 0.0)
    mshr_release_at(ms.mshr, sm, t)
    w = cache_victim(c, sm, s)
    if c.tag[sm, s, w] >= 0 and c.dirty[sm, s, w]:
        mem_ctr[MC_L1_WRITEBACK] += 1
        l2_request(ms, c.tag[sm, s, w] * line_bytes, line_bytes, True, False, start, stamp, icfg, fcfg, mem_ctr,
                   mem_fctr, 0.0)
    c.dirty[sm, s, w] = 0
    c.tag[sm, s, w] = line
    c.lru[sm, s, w] = stamp
    ready[sm, s, w] = t
    return t


@inline_unit
def front_store_line(ms, level, sm, addr_seg, seg, t_issue, hit_lat, stamp, icfg, fcfg, mem_ctr, mem_fctr):
    """Local-memory store into a per-SM level: write-back, write-allocate (no fetch); a dirty
    victim goes to L2. Returns the completion time."""
    c = ms.caches[level]
    line = addr_seg // seg
    s1 = line % c.tag.shape[1]
    mem_ctr[MC_L1_ACCESS] += 1
    w1 = cache_find(c, sm, s1, line)
    if w1 >= 0:
        mem_ctr[MC_L1_HIT] += 1
    else:
        mem_ctr[MC_L1_MISS] += 1
        w1 = cache_victim(c, sm, s1)
        if c.tag[sm, s1, w1] >= 0 and c.dirty[sm, s1, w1]:
            mem_ctr[MC_L1_WRITEBACK] += 1
            l2_request(ms, c.tag[sm, s1, w1] * seg, seg, True, False, t_issue, stamp, icfg, fcfg, mem_ctr, mem_fctr,
                       0.0)
        c.tag[sm, s1, w1] = line
        c.ready[sm, s1, w1] = t_issue + hit_lat
    c.dirty[sm, s1, w1] = 1
    c.lru[sm, s1, w1] = stamp
    return t_issue + hit_lat


# ---- device-memory checks --------------------------------------------------------------------------
E_OK, E_ADDR_RANGE, E_MISALIGNED, E_SHARED_RANGE, E_LOCAL_RANGE, E_ALLOC_RANGE = 0, 1, 2, 7, 8, 11


@inline_unit
def allocation_of(alloc_start, alloc_end, byte):
    """Index of the allocation holding the 4-byte word at `byte`, or -(1 + index of the nearest
    allocation below it) when the word is outside every allocation (binary search; sorted)."""
    lo = 0
    hi = alloc_start.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if alloc_start[mid] <= byte:
            lo = mid + 1
        else:
            hi = mid
    k = lo - 1
    if k >= 0 and byte + 4 <= alloc_end[k]:
        return k
    return -(1 + k)


@inline_unit
def _jitter(rng, max_extra):
    """xorshift64*: a seeded pseudo-random extra delay in [0, max_extra) cycles."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return np.float64((x * np.uint64(2685821657736338717)) >> np.uint64(40)) % max_extra


@inline_unit
def _set_error(err, code, pc, g, lane, addr, cycle, block, extra):
    if err[0] == E_OK:
        err[0] = code
        err[1] = pc
        err[2] = g
        err[3] = lane
        err[4] = addr
        err[5] = cycle
        err[6] = block
        err[7] = extra


# ---- one warp memory instruction ---------------------------------------------------------------------
@inline_unit
def memory_op(op, mod, d, a, b, c, imm, g, sm, sched, mask, cycle, icfg, fcfg, ms, warps, scr, ctrs, stamp):
    """Execute a load/store/atomic for the lanes in mask and time it. Results in scr.mem_out =
    [completion time, transactions, sectors, replays (issue slots beyond the first)]; a fault is
    recorded in ctrs.err (the caller fills in the pc)."""
    regs_u = warps.regs_u
    mem_u = ms.mem_u
    shared_u = ms.shared_u
    word_buf = scr.word
    out = scr.mem_out
    mem_ctr = ctrs.mem_ctr
    mem_fctr = ctrs.mem_fctr
    err = ctrs.err
    alloc_start = ms.alloc_start
    alloc_end = ms.alloc_end
    space = mod & 15
    width = (mod >> 4) & 15
    off = np.int64(imm)
    timing = icfg[K.IC_TIMING] != 0
    is_load = op < isa.OP_ST_FIRST
    is_store = op >= isa.OP_ST_FIRST and op < isa.OP_ATOM_FIRST
    atom = (mod >> 8) & 15
    nbytes = 4 * width
    bslot = warps.block[g]
    shared_words = icfg[K.IC_SHARED_WORDS]
    shared_base = bslot * shared_words
    local_words = icfg[K.IC_LOCAL_WORDS]
    local_base_word = icfg[K.IC_LOCAL_BASE] // 4
    check_alloc = icfg[K.IC_CHECK_ALLOC] != 0
    null_guard = icfg[K.IC_NULL_GUARD]
    mem_bytes = icfg[K.IC_MEM_BYTES]
    local_base = icfg[K.IC_LOCAL_BASE]
    # ---- addresses and functional effect, lane by lane -----------------------------------------------
    n_words = 0
    cur_start = np.int64(0)  # the allocation the last checked word was in (most words share one)
    cur_end = np.int64(0)
    # the active lanes in ascending order, one set bit at a time (a branch per lane on the mask
    # would mispredict on divergent warps)
    rest = np.int64(mask) & 0xFFFFFFFF
    while rest != 0:
        low = rest & -rest
        lane = popcount32(low - 1)
        rest ^= low
        addr = np.int64(regs_u[g, a, lane]) + off
        if addr & (nbytes - 1) != 0:  # nbytes is 4, 8 or 16
            _set_error(err, E_MISALIGNED, 0, g, lane, addr, cycle, bslot, nbytes)
            return
        if space == isa.SPACE_SHARED:
            for k in range(width):
                byte = addr + 4 * k
                if byte < 0 or byte >= 4 * shared_words:
                    _set_error(err, E_SHARED_RANGE, 0, g, lane, addr, cycle, bslot, 4 * shared_words)
                    return
                word = shared_base + (byte >> 2)
                word_buf[n_words] = word  # shared memory: every word (banks)
                n_words += 1
                if is_load:
                    regs_u[g, d + k, lane] = shared_u[word]
                elif is_store:
                    shared_u[word] = regs_u[g, b + k, lane]
                else:
                    regs_u[g, d, lane] = _atomic(shared_u, word, atom, regs_u[g, b, lane], regs_u[g, c, lane])
            continue
        # global, local, read-only: the range tests are monotonic in the address, so the first and
        # the last word decide for the whole (aligned, at most 16-B) access
        last = addr + nbytes - 4
        if space == isa.SPACE_LOCAL:
            if addr < 0 or last >= 4 * local_words:
                _set_error(err, E_LOCAL_RANGE, 0, g, lane, addr, cycle, bslot, 4 * local_words)
                return
            # CUDA interleaves local memory by lane: word j of consecutive lanes is adjacent
            word0 = local_base_word + (g * local_words + (addr >> 2)) * 32 + lane
            step = 32
        else:
            in_alloc = not check_alloc or (addr >= cur_start and last + 4 <= cur_end)
            if addr < null_guard or last + 4 > mem_bytes or last >= local_base or not in_alloc:
                # slow path: word by word, as the checks are defined (names the first bad word)
                for k in range(width):
                    byte = addr + 4 * k
                    if byte < null_guard or byte + 4 > mem_bytes or byte >= local_base:
                        _set_error(err, E_ADDR_RANGE, 0, g, lane, addr, cycle, bslot, local_base)
                        return
                    if check_alloc and not (byte >= cur_start and byte + 4 <= cur_end):
                        k_alloc = allocation_of(alloc_start, alloc_end, byte)
                        if k_alloc < 0:
                            _set_error(err, E_ALLOC_RANGE, 0, g, lane, addr, cycle, bslot, -1 - k_alloc)
                            return
                        cur_start = alloc_start[k_alloc]
                        cur_end = alloc_end[k_alloc]
            word0 = addr >> 2
            step = 1
        if step == 1:
            # one coalescer entry per lane: an aligned access of at most 16 B lies in one 32-B
            # sector and one segment, so the lane's other words add no segment, sector or line
            word_buf[n_words] = word0
            n_words += 1
        else:  # local vectors: the lane's words are 32 words (128 B) apart
            for k in range(width):
                word_buf[n_words] = word0 + k * step
                n_words += 1
        if is_load:
            for k in range(width):
                regs_u[g, d + k, lane] = mem_u[word0 + k * step]
        elif is_store:
            for k in range(width):
                mem_u[word0 + k * step] = regs_u[g, b + k, lane]
        else:
            regs_u[g, d, lane] = _atomic(mem_u, word0, atom, regs_u[g, b, lane], regs_u[g, c, lane])
    out[0] = cycle + fcfg[K.FC_LAT_MEM_FUNCTIONAL]
    out[1] = 1
    out[2] = 1
    out[3] = 0
    if not timing or n_words == 0:
        return
    if space == isa.SPACE_SHARED:
        _shared_timing(n_words, is_load, is_store, cycle, icfg, fcfg, scr, mem_ctr)
    else:
        _global_timing(space, is_load, is_store, n_words, mask, nbytes, sm, sched, cycle, icfg, fcfg, ms, scr, mem_ctr,
                       mem_fctr, stamp)
    jitter = icfg[K.IC_JITTER_CYCLES]
    if jitter > 0:
        out[0] += _jitter(ms.rng, jitter)


@inline_unit
def _atomic(mem, word, atom, v, cmp_new):
    """Read-modify-write of one word; returns the old value."""
    old = mem[word]
    if atom == isa.ATOM_ADD:
        new = old + v
    elif atom == isa.ATOM_INC:
        new = np.uint32(0) if old >= v else old + np.uint32(1)
    elif atom == isa.ATOM_MIN:
        new = np.uint32(min(np.int32(old), np.int32(v)))
    elif atom == isa.ATOM_MAX:
        new = np.uint32(max(np.int32(old), np.int32(v)))
    elif atom == isa.ATOM_EXCH:
        new = v
    else:  # cas: v is the compare value, cmp_new the new value
        new = cmp_new if old == v else old
    mem[word] = new
    return old


@inline_unit
def _shared_timing(n_words, is_load, is_store, cycle, icfg, fcfg, scr, mem_ctr):
    """Shared memory: bank conflicts serialize (degree = max over banks of distinct words)."""
    word_buf = scr.word
    out = scr.mem_out
    n_banks = icfg[K.IC_SHARED_BANKS]
    degree = 1
    distinct = 0
    for i in range(n_words):
        w = word_buf[i]
        first = True
        for j in range(i):
            if word_buf[j] == w:
                first = False
                break
        if not first:
            continue
        distinct += 1
        cnt = 1
        for j in range(i):
            wj = word_buf[j]
            if (wj - w) % n_banks == 0 and wj != w:
                dup = False
                for k2 in range(j):
                    if word_buf[k2] == wj:
                        dup = True
                        break
                if not dup:
                    cnt += 1
        degree = max(degree, cnt)
    mem_ctr[MC_SHARED_REQUESTS] += 1
    mem_ctr[MC_SHARED_BANK_CONFLICTS] += degree - 1
    if not (is_load or is_store):
        # same-address shared atomics serialize on top of bank conflicts
        same = 1
        for i in range(n_words):
            cnt = 0
            for j in range(n_words):
                if word_buf[j] == word_buf[i]:
                    cnt += 1
            same = max(same, cnt)
        mem_ctr[MC_ATOMICS] += n_words
        mem_ctr[MC_ATOMIC_CONFLICTS] += n_words - distinct
        serial = max(degree, same)
        out[0] = cycle + fcfg[K.FC_SHARED_LAT] + serial * fcfg[K.FC_SHARED_ATOM]
    else:
        out[0] = cycle + fcfg[K.FC_SHARED_LAT] + (degree - 1)
    out[1] = degree
    out[2] = 0
    out[3] = degree - 1 if icfg[K.IC_REPLAYS] != 0 else 0


@inline_unit
def log2_pow2(x):
    """log2 of a power of two (line and sector sizes are validated powers of two)."""
    n = 0
    while (np.int64(1) << n) < x:
        n += 1
    return n


@inline_unit
def _add_distinct(buf, n, value):
    """Append value to buf[:n] unless present (first-touch order); returns the new length. The
    last entry is tested first: consecutive lanes usually share a segment."""
    if n > 0 and buf[n - 1] == value:
        return n
    hit = 0
    for j in range(n - 1):  # no early exit: the loop is a vectorized or-reduction, no mispredicted exit
        hit |= np.int64(buf[j] == value)
    if hit != 0:
        return n
    buf[n] = value
    return n + 1


@inline_unit
def _index_in_distinct(buf, n, value):
    """Position of value in buf[:n], appending it if absent (first-touch order); returns
    (position, new length)."""
    k = n
    for j in range(n):  # the first match, as a min-reduction without an early exit (vectorizes)
        k = min(k, j if buf[j] == value else n)
    if k == n:
        buf[k] = value
        n += 1
    return k, n


@inline_unit
def coalesce(word_buf, n_words, seg, sector, line_bytes, seg_buf, sec_buf, line_buf):
    """The coalescer: the distinct `seg`-byte segments (transactions), 32-B sectors and
    L1-line-sized blocks (LSU passes) that the words touch, in first-touch order.
    Returns (n_seg, n_sec, n_lines). Sizes are powers of two: shifts, not divisions (this loop
    runs for every word of every memory instruction)."""
    seg_shift = log2_pow2(seg) - 2  # word index -> segment
    sec_shift = log2_pow2(sector) - 2
    n_seg = 0
    n_sec = 0
    for i in range(n_words):
        w = word_buf[i]
        s_id = w >> seg_shift
        n_seg = _add_distinct(seg_buf, n_seg, s_id)
        n_sec = _add_distinct(sec_buf, n_sec, w >> sec_shift)
    # replays: the LSU makes one pass per distinct L1-line-sized (128 B) block the warp touches
    if seg == line_bytes:
        return n_seg, n_sec, n_seg
    line_shift = log2_pow2(line_bytes) - log2_pow2(sector)
    n_lines = 0
    for i in range(n_sec):
        n_lines = _add_distinct(line_buf, n_lines, sec_buf[i] >> line_shift)
    return n_seg, n_sec, n_lines


@inline_unit
def sched_load_delay(sched_loads, row, cycle, done, fcfg, mem_fctr):
    """The scheduler's loads in flight (their completion times in sched_loads[row], SCHED_LOAD_SLOTS of
    them kept) delay this load FC_SCHED_LOAD_LAT each beyond FC_SCHED_LOAD_FREE, at most
    FC_SCHED_LOAD_MAX; its own completion then takes the slot of the one done earliest."""
    n = 0
    oldest = 0
    for k in range(SCHED_LOAD_SLOTS):
        if sched_loads[row, k] > cycle:
            n += 1
        if sched_loads[row, k] < sched_loads[row, oldest]:
            oldest = k
    extra = min(fcfg[K.FC_SCHED_LOAD_MAX], fcfg[K.FC_SCHED_LOAD_LAT] * max(0.0, n - fcfg[K.FC_SCHED_LOAD_FREE]))
    mem_fctr[MF_SCHED_LOAD_DELAY] += extra
    done += extra
    sched_loads[row, oldest] = done
    return done


@inline_unit
def bank_wavefronts(word_buf, n_words, distinct_buf, bank_count):
    """The L1 data banks' wavefronts of a request: the most distinct 32-bit words (of any lines) that
    fall in one of the 32 banks (word index mod 32); lanes reading the same word share it."""
    for b in range(32):
        bank_count[b] = 0
    n_distinct = 0
    most = 0
    for i in range(n_words):
        w = word_buf[i]
        n_new = _add_distinct(distinct_buf, n_distinct, w)
        if n_new != n_distinct:
            n_distinct = n_new
            c = bank_count[w & 31] + 1
            bank_count[w & 31] = c
            most = max(most, c)
    return most


@inline_unit
def _global_timing(space, is_load, is_store, n_words, mask, nbytes, sm, sched, cycle, icfg, fcfg, ms, scr, mem_ctr,
                   mem_fctr, stamp):
    """Global, local and read-only accesses: coalesce, then walk each transaction through the
    hierarchy (front level -> L2 -> DRAM); atomics are performed at L2."""
    word_buf = scr.word
    seg_buf = scr.seg
    out = scr.mem_out
    level = icfg[K.IC_FRONT_GLOBAL + space]  # per-SM level this space's loads use (-1: none)
    if space == isa.SPACE_GLOBAL and not is_load:
        level = -1  # global stores and atomics go to L2 in sectors (write-evict L1)
    if level >= 0:
        seg = icfg[K.IC_LEVEL_LINE + level]
    else:  # uncached loads, stores (write-evict L1 for global) and atomics: 32-B sectors to L2
        seg = icfg[K.IC_SECTOR]
    sector = icfg[K.IC_SECTOR]
    line_bytes = icfg[K.IC_L1_LINE]
    n_seg, n_sec, n_lines = coalesce(word_buf, n_words, seg, sector, line_bytes, seg_buf, scr.sec, scr.line)
    out[1] = n_seg
    out[2] = n_sec
    out[3] = n_lines - 1 if icfg[K.IC_REPLAYS] != 0 else 0
    done = np.float64(cycle)
    global_front = icfg[K.IC_FRONT_GLOBAL + isa.SPACE_GLOBAL]
    # the L1 tag stage (Volta+): the SM's one stage looks the request's distinct tag lines up,
    # tag_cycles each, after the requests before it; its lines reach the cache tag_spacing apart
    tag_cycles = fcfg[K.FC_TAG_CYCLES]
    t_start = np.float64(cycle)
    n_tag = 0
    if tag_cycles > 0.0 and (is_load or is_store):
        t_start = max(t_start, ms.tag_free[sm])
        mem_fctr[MF_L1_TAG_WAIT] += t_start - cycle
    if not (is_load or is_store):
        # global atomics: performed at L2, lanes on the same address serialize
        mem_ctr[MC_ATOMICS] += n_words
        distinct = 0
        atom_service = fcfg[K.FC_ATOM_SERVICE]
        for i in range(n_words):
            first = True
            for j in range(i):
                if word_buf[j] == word_buf[i]:
                    first = False
                    break
            if not first:
                continue
            distinct += 1
            cnt = 0
            for j in range(n_words):
                if word_buf[j] == word_buf[i]:
                    cnt += 1
            byte = word_buf[i] * 4
            t = l2_request(ms, byte, 4, True, True, cycle + i, stamp, icfg, fcfg, mem_ctr, mem_fctr,
                           cnt * atom_service / 32.0)
            done = max(done, t + (cnt - 1) * atom_service)
            if global_front >= 0:  # atomics bypass the front level; drop a stale copy
                cache_invalidate(ms.caches[global_front], sm, byte // icfg[K.IC_LEVEL_LINE + global_front])
        mem_ctr[MC_ATOMIC_CONFLICTS] += n_words - distinct
        out[0] = done
        return
    tag_buf = scr.line  # free here: coalesce's line list is only counted
    banked = tag_cycles > 0.0 and fcfg[K.FC_BANK_CONFLICTS] != 0.0
    n_bank = 0
    n_tag_all = 1
    if tag_cycles > 0.0:
        # the data banks' wavefronts (scr.sec is free: coalesce's sector list is only counted), counted
        # in both modes; with bank conflicts they also time the request
        n_bank = bank_wavefronts(word_buf, n_words, scr.sec, scr.bank)
        mem_ctr[MC_L1_DATA_WAVEFRONTS] += max(n_bank, nbytes >> 2)
        if banked:  # the request's distinct tag lines, to spread its bank wavefronts over them
            n_tag_all = 0
            for i in range(n_seg):
                n_tag_all = _add_distinct(tag_buf, n_tag_all, (seg_buf[i] * seg) >> icfg[K.IC_TAG_SHIFT])
    for i in range(n_seg):
        addr_seg = seg_buf[i] * seg
        if tag_cycles > 0.0:  # the segment's tag line is the request's k-th distinct one
            k, n_tag = _index_in_distinct(tag_buf, n_tag, addr_seg >> icfg[K.IC_TAG_SHIFT])
            if banked:  # its bank wavefront, or its place in the tag lookups, whichever is later
                t_issue = t_start + max(((k * n_bank) // n_tag_all) * fcfg[K.FC_TAG_SPACING], k / fcfg[K.FC_TAG_LPC])
            else:
                t_issue = t_start + k * fcfg[K.FC_TAG_SPACING]
        else:
            t_issue = np.float64(cycle + i)  # the LSU handles one transaction per cycle
        if is_load:
            if level >= 0:
                # per-SM level k counts into mem_ctr[3k], [3k + 1], [3k + 2] (LEVEL_COUNTERS)
                t = front_load_line(ms, level, sm, addr_seg, seg, t_issue, fcfg[K.FC_LEVEL_HIT + level], stamp,
                                    icfg, fcfg, mem_ctr, mem_fctr, 3 * level, 3 * level + 1, 3 * level + 2)
            else:
                start = mshr_acquire(ms.mshr, sm, t_issue, mem_ctr, mem_fctr)
                t = l2_request(ms, addr_seg, seg, False, True, start, stamp, icfg, fcfg, mem_ctr, mem_fctr, 0.0)
                mshr_release_at(ms.mshr, sm, t)
        elif level >= 0:  # local stores
            t = front_store_line(ms, level, sm, addr_seg, seg, t_issue, fcfg[K.FC_LEVEL_HIT + level], stamp, icfg,
                                 fcfg, mem_ctr, mem_fctr)
        else:
            if space == isa.SPACE_GLOBAL and global_front >= 0:
                # global stores: write-evict the front level (Fermi), write to L2
                if cache_invalidate(ms.caches[global_front], sm, addr_seg // icfg[K.IC_LEVEL_LINE + global_front]):
                    mem_ctr[MC_L1_EVICT_ON_WRITE] += 1
            t = l2_request(ms, addr_seg, seg, True, False, t_issue, stamp, icfg, fcfg, mem_ctr, mem_fctr, 0.0)
        done = max(done, t)
    if tag_cycles > 0.0:
        busy = n_tag * tag_cycles
        if banked:  # the tag lookups of its lines, or its conflicting bank wavefronts
            busy = max(min(n_tag / fcfg[K.FC_TAG_SMALL_LPC], fcfg[K.FC_TAG_REQUEST] + n_tag / fcfg[K.FC_TAG_LPC]),
                       n_bank * tag_cycles)
        if is_load:
            # the data stage returns one 32-bit word per lane per FC_DATA_CYCLES (0: not modelled),
            # whatever the lanes: in the tag stage's time (one resource), or in a stage of its own
            # after it (pipelined), whose queue delays this load's data
            data = (nbytes >> 2) * fcfg[K.FC_DATA_CYCLES]
            mem_fctr[MF_L1_DATA_BUSY] += data
            if fcfg[K.FC_DATA_PIPELINED] != 0.0:
                d_start = max(t_start, ms.data_free[sm])
                ms.data_free[sm] = d_start + data
                mem_fctr[MF_L1_DATA_WAIT] += d_start - t_start
                done += d_start - t_start
            else:
                busy = max(busy, data)
            if nbytes > 4:  # a vector load's lanes return in groups of 128 B / nbytes lanes
                lanes = 128 // nbytes
                lane_bits = (np.int64(1) << lanes) - 1
                groups = 0
                for grp in range(32 // lanes):
                    if (np.int64(mask) >> (grp * lanes)) & lane_bits != 0:
                        groups += 1
                done += fcfg[K.FC_VEC_LAT] + (groups - 1) * fcfg[K.FC_GROUP_LAT]
        ms.tag_free[sm] = t_start + busy
        mem_fctr[MF_L1_STAGE_BUSY] += busy
        mem_ctr[MC_L1_TAG_LOOKUPS] += n_tag
        if is_load and fcfg[K.FC_SCHED_LOAD_LAT] > 0.0:
            done = sched_load_delay(ms.sched_loads, sm * icfg[K.IC_N_SCHED] + sched, cycle, done, fcfg, mem_fctr)
    out[0] = done


def naive_coalesce(addresses, width_bytes, segment_bytes):
    """Slow, obvious reference for the coalescer: the distinct segments touched by the active
    lanes' accesses (addresses: list of byte addresses of active lanes)."""
    segs = set()
    for a in addresses:
        for byte in range(a, a + width_bytes):
            segs.add(byte // segment_bytes)
    return sorted(segs)
