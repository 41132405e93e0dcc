"""Small helpers shared by the simulator tests: tiny machines and a one-call launch."""
from __future__ import annotations

import numpy as np

from simt_sim.config import GTX590, GPUConfig
from simt_sim.device import Device

# One SM, one scheduler, no replays: exact, hand-derivable timing.
TINY = GTX590.with_(name="tiny", n_sm=1, n_schedulers=1, max_warps_per_sm=8, max_blocks_per_sm=8, issue_interval=1)


def launch(program, grid=1, block=32, args=None, config: GPUConfig = TINY, timing=True, out_words=0,
           inputs: dict | None = None, max_cycles=None):
    """Launch `program`; `inputs` maps param name -> numpy array uploaded first; an "out" buffer of
    out_words words is allocated when out_words > 0. Returns (stats, device, addresses)."""
    dev = Device(config, timing=timing)
    addrs = {}
    for name, arr in (inputs or {}).items():
        addrs[name] = dev.upload(arr)
    if out_words:
        addrs["out"] = dev.malloc(4 * out_words)
    params = dict(args or {})
    params.update({k: v for k, v in addrs.items() if k in program.params})
    stats = dev.launch(program, grid, block, params, max_cycles=max_cycles)
    return stats, dev, addrs


def out_array(dev, addrs, n, dtype=np.int32):
    return dev.download(addrs["out"], n, dtype)


# ---- the shared semantics suite: one test, four backends (tests 21x, 22x) -------------------------
# "golden" is simt_sim.naive (an independent untimed interpreter); the other three are the engine:
# functional-only, timing, and timing with seeded random extra memory latency. Every engine run is
# also compared with the golden model's run of the same launch: the whole memory image (heap, and
# local memory when every block ran in the slot the engine gives it) and the architectural
# counters, the active-lane histogram and the per-pc counts must be identical.
import re  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from hashlib import sha256  # noqa: E402

import pytest  # noqa: E402

from simt_sim import naive  # noqa: E402
from simt_sim.device import SimulationError  # noqa: E402

BACKENDS = ("golden", "functional", "timing", "timing_jitter")
JITTER_SEED = 20240607
# two SMs (block order matters), small enough for quick launches; timing as on GTX590
SUITE = GTX590.with_(name="suite", n_sm=2, max_warps_per_sm=16, max_blocks_per_sm=4)
_GOLDEN_CACHE: dict = {}


@dataclass
class BackendRun:
    backend: str
    memory: np.ndarray  # device memory after the launch (uint32 words)
    addrs: dict  # param name -> byte address of the buffers the helper allocated
    arch: dict  # KernelStats.architectural() shape
    shared_requests: dict  # region -> shared-memory requests
    histogram: dict  # region -> 33 active-lane counts
    per_pc: dict  # warp_insts / thread_insts per instruction
    local_base: int
    stats: object = None  # KernelStats for engine backends

    def out(self, n, dtype=np.int32, name="out"):
        """n values of `dtype` at buffer `name` (default: the "out" buffer)."""
        a = self.addrs[name] // 4
        words = -(-n * np.dtype(dtype).itemsize // 4)
        return self.memory[a:a + words].view(dtype)[:n].copy()

    def total(self, counter):
        return sum(c[counter] for c in self.arch.values())


@dataclass
class ErrorInfo:
    kind: str
    pc: int
    warp: int
    block: int
    lane: int
    address: int | None
    message: str


def _device(backend, config):
    if backend == "timing_jitter":
        try:
            return Device(config, timing=True, memory_jitter_seed=JITTER_SEED)
        except TypeError:
            pytest.skip("engine without memory_jitter_seed yet")
    return Device(config, timing=backend != "functional")


def _prepare(backend, program, inputs, out_words, args, config):
    dev = _device(backend, config) if backend != "golden" else Device(config, timing=False)  # golden: allocator only
    addrs = {}
    for name, arr in (inputs or {}).items():
        addrs[name] = dev.upload(np.asarray(arr))
    if out_words:
        addrs["out"] = dev.malloc(4 * out_words)
    params = dict(args or {})
    params.update({k: v for k, v in addrs.items() if k in program.params})
    heap_end = max((a + n for a, n in dev.allocations), default=naive.NULL_GUARD)
    return dev, addrs, params, heap_end


def _golden(program, config, grid, block, params, image, heap_end, max_warp_insts):
    key = (program.name, program.code.tobytes(), program.n_regs, program.n_preds, tuple(program.regions),
           program.local_bytes, program.shared_bytes, tuple(program.params), config, grid, block,
           tuple(sorted(params.items())), sha256(image.tobytes()).hexdigest(), heap_end, max_warp_insts)
    if key not in _GOLDEN_CACHE:
        try:
            _GOLDEN_CACHE[key] = naive.run(program, config, grid, block, params, image, heap_end,
                                           max_warp_insts=max_warp_insts)
        except naive.GoldenError as e:
            _GOLDEN_CACHE[key] = e
    return _GOLDEN_CACHE[key]


def _golden_run(res, addrs):
    return BackendRun("golden", res.memory.copy(), addrs, res.architectural(),
                      {r: c["shared_requests"] for r, c in res.counters.items()}, res.active_lane_histogram,
                      res.per_pc, res.local_base)


def _compare_with_golden(run: BackendRun, gold, heap_end):
    """The engine run must equal the golden model's: memory word for word, and every counter."""
    n = max(len(run.memory), len(gold.memory))
    eng = np.zeros(n, np.uint32)
    eng[:len(run.memory)] = run.memory
    ref = np.zeros(n, np.uint32)
    ref[:len(gold.memory)] = gold.memory
    end = n if gold.local_layout_exact else gold.local_base // 4  # multi-wave: block slots may differ
    diff = np.flatnonzero(eng[:end] != ref[:end])
    if len(diff):
        w = int(diff[0])
        where = "local" if 4 * w >= gold.local_base else "heap"
        raise AssertionError(f"{run.backend}: memory differs from the golden model at {len(diff)} words; first at "
                             f"byte {4 * w:#x} ({where}): engine {int(eng[w]):#010x}, golden {int(ref[w]):#010x}")
    assert run.arch == gold.architectural(), f"{run.backend}: architectural counters differ from the golden model"
    assert run.shared_requests == {r: c["shared_requests"] for r, c in gold.counters.items()}
    assert run.histogram == gold.active_lane_histogram, f"{run.backend}: active-lane histogram differs"
    assert run.per_pc == gold.per_pc, f"{run.backend}: per-instruction counts differ"


def run_on(backend, program, grid=1, block=32, inputs=None, out_words=0, args=None, config=SUITE,
           max_warp_insts=1_000_000) -> BackendRun:
    """Launch `program` on `backend` (see BACKENDS): `inputs` maps param name -> array uploaded
    first, an "out" buffer of out_words words is allocated last. Engine backends are checked
    against the golden model (memory image and counters) before the run is returned."""
    dev, addrs, params, heap_end = _prepare(backend, program, inputs, out_words, args, config)
    image = dev.mem_u32.copy()
    gold = _golden(program, config, grid, block, params, image, heap_end, max_warp_insts)
    if backend == "golden":
        if isinstance(gold, Exception):
            raise gold
        return _golden_run(gold, addrs)
    st = dev.launch(program, grid, block, params)
    run = BackendRun(backend, dev.mem_u32.copy(), addrs, st.architectural(),
                     {r: c["shared_requests"] for r, c in st.counters.items()}, st.active_lane_histogram,
                     # the execution counts (warp_cycles is timing, which the golden model has not)
                     {k: [int(x) for x in st.per_pc[k]] for k in ("warp_insts", "thread_insts")}, gold.local_base if not
                     isinstance(gold, Exception) else -1, st)
    if isinstance(gold, Exception):
        raise AssertionError(f"{backend}: the engine completed, the golden model raised {gold}")
    _compare_with_golden(run, gold, heap_end)
    return run


_ENGINE_ERROR = re.compile(r"kernel '(?P<kernel>[^']*)': (?P<kind>.+?) at cycle \d+"
                           r"(?:, pc (?P<pc>-?\d+)(?: \([^)]*\))?)?(?:, warp slot (?P<warp>\d+) \(block (?P<block>\d+)\))?"
                           r"(?:, lane (?P<lane>\d+))?(?:, address (?P<addr>0x[0-9a-f]+|-0x[0-9a-f]+))?")


def error_on(backend, program, grid=1, block=32, inputs=None, out_words=0, args=None, config=SUITE,
             max_warp_insts=1_000_000) -> ErrorInfo:
    """Launch a program that must fail; returns what the backend reported. Engine backends must
    report the same kind, pc, warp slot, block, lane and address as the golden model."""
    dev, addrs, params, heap_end = _prepare(backend, program, inputs, out_words, args, config)
    gold = _golden(program, config, grid, block, params, dev.mem_u32.copy(), heap_end, max_warp_insts)
    if not isinstance(gold, naive.GoldenError):
        raise AssertionError(f"the golden model completed {program.name!r} without an error")
    ref = ErrorInfo(gold.kind, gold.pc, gold.warp, gold.block, gold.lane, gold.address, str(gold))
    if backend == "golden":
        return ref
    with pytest.raises(SimulationError) as e:
        dev.launch(program, grid, block, params)
    msg = str(e.value)
    m = _ENGINE_ERROR.match(msg)
    assert m, msg

    def num(k, default=-1):
        return int(m[k], 0) if m[k] is not None else default
    got = ErrorInfo(m["kind"], num("pc"), num("warp"), num("block"), num("lane"), num("addr", None), msg)
    assert (got.kind, got.pc, got.warp, got.block, got.lane, got.address) == \
        (ref.kind, ref.pc, ref.warp, ref.block, ref.lane, ref.address), f"engine: {msg}\ngolden: {ref.message}"
    return got
