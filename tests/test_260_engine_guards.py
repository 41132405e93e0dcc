"""Engine guards: per-allocation bounds checks (memcheck), the wall-clock budget and Ctrl-C
(the jitted loop pauses and resumes), pause/resume leaving every statistic unchanged, and the
seeded memory-latency jitter."""
import _thread
import threading
import time

import numpy as np
import pytest

from simt_sim.builder import KernelBuilder
from simt_sim.config import GTX590
from simt_sim.device import Device, SimulationError
from simt_helpers import TINY


def _store_at(offset_words):
    b = KernelBuilder("store_past_end")
    b.st("global", b.param("dst"), b.mov(7), offset=4 * offset_words)
    return b.build()


def test_261_store_past_an_allocation_names_it():
    dev = Device(TINY)
    a = dev.malloc(16)  # 4 words at 0x100
    dev.malloc(16)      # the next allocation starts at 0x200 (256-B alignment)
    with pytest.raises(SimulationError) as e:
        dev.launch(_store_at(4), 1, 1, {"dst": a})  # word 4 = byte 0x110: just past the end
    msg = str(e.value)
    assert "address outside every allocation (memcheck)" in msg and "pc 2 (st.global)" in msg  # ldparam, mov, st
    assert "lane 0, address 0x110: 0 bytes past the end of allocation #0 [0x100, 0x110) of 16 bytes" in msg


def test_262_memcheck_off_lets_the_store_reach_the_gap():
    # with check_allocations=False only the heap bounds hold: the store lands in the alignment gap
    dev = Device(TINY, check_allocations=False)
    a = dev.malloc(16)
    dev.malloc(16)
    dev.launch(_store_at(4), 1, 1, {"dst": a})
    assert dev.mem_u32[(a + 16) // 4] == 7


def test_263_in_bounds_accesses_pass_memcheck():
    dev = Device(TINY)
    a = dev.malloc(16)
    dev.launch(_store_at(3), 1, 1, {"dst": a})  # the last word of the allocation
    assert dev.download(a, 4, np.uint32).tolist() == [0, 0, 0, 7]


def _spin():
    b = KernelBuilder("spin_forever")
    i = b.mov(0)
    with b.while_(lambda: b.isetp("ge", i, 0)):  # i counts up from 0 and stays >= 0 for 2^31 trips
        b.iadd(i, 1, out=i)
    return b.build()


def test_264_wall_clock_budget_stops_a_runaway_launch_with_a_warp_dump():
    dev = Device(GTX590.with_(n_sm=2), wall_clock_budget_s=0.5, pause_visits=2000)
    t0 = time.perf_counter()
    with pytest.raises(SimulationError) as e:
        dev.launch(_spin(), 4, 64)
    assert time.perf_counter() - t0 < 10
    msg = str(e.value)
    assert "watchdog: wall-clock budget exceeded" in msg and "(budget 0.5 s)" in msg
    assert "warp dump (slot: block, pc, active mask, waiting on):" in msg and "warp 0: block 0, pc" in msg


def test_265_ctrl_c_interrupts_a_launch_within_a_second():
    dev = Device(GTX590.with_(n_sm=2), pause_visits=2000)
    prog = _spin()
    timer = threading.Timer(0.5, _thread.interrupt_main)
    t0 = time.perf_counter()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        dev.launch(prog, 4, 64)
    assert time.perf_counter() - t0 < 3.0


@pytest.mark.parametrize("timing", [True, False])
def test_266_pausing_every_few_visits_changes_no_statistic(timing):
    from simt_sim.bench import bench_kernel
    prog = bench_kernel(False)
    out = []
    for pause in (1 << 18, 7):
        dev = Device(GTX590.with_(n_sm=2), timing=timing, pause_visits=pause)
        table = dev.upload(np.arange(4096, dtype=np.uint32))
        res = dev.malloc(4 * 8 * 128)
        st = dev.launch(prog, 8, 128, {"table": table, "out": res, "mask": 4095})
        d = st.to_dict()
        d["engine"].pop("wall_s")
        out.append((d, dev.download(res, 8 * 128).tolist()))
    assert out[0] == out[1]


def test_267_memory_jitter_is_seeded_and_moves_timing_only():
    from simt_sim.bench import bench_kernel
    prog = bench_kernel(True)

    def run(seed):
        dev = Device(GTX590.with_(n_sm=2), memory_jitter_seed=seed)
        table = dev.upload(np.arange(4096, dtype=np.uint32))
        res = dev.malloc(4 * 4 * 128)
        st = dev.launch(prog, 4, 128, {"table": table, "out": res, "mask": 4095})
        return st.cycles, st.architectural(), dev.download(res, 4 * 128).tolist()

    a, b, c = run(1), run(1), run(2)
    assert a == b                       # same seed: identical
    assert a[0] != c[0]                 # another seed: other timing ...
    assert a[1:] == c[1:]               # ... same architectural results
    with pytest.raises(ValueError, match="memory_jitter_seed"):
        Device(GTX590, memory_jitter_seed=-1)


def test_268_the_numba_cache_guard_hashes_every_module_the_jitted_engine_imports():
    # numba keys a cached function on its own file only: every package module that engine.py
    # and the modules it inlines import must be hashed by the guard in simt_sim/__init__.py,
    # or an edit there would leave stale machine code in the cache
    import re
    from pathlib import Path

    import simt_sim

    here = Path(simt_sim.__file__).parent
    hashed = set(simt_sim._ENGINE_SOURCES)
    todo, seen = ["engine.py"], set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for mod in re.findall(r"^from \.(\w+) import", (here / f).read_text(), re.M):
            todo.append(mod + ".py")
        for mod in re.findall(r"^from \. import ([\w, ]+)", (here / f).read_text(), re.M):
            todo.extend(m.strip().split(" as ")[0] + ".py" for m in mod.split(","))
    assert seen - hashed == set()
    assert {"engine.py", "memory.py", "bits.py", "isa.py", "knobs.py", "state.py", "jit.py"} <= seen
