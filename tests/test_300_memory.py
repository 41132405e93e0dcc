"""Memory system: coalescing and replays, caches (LRU, exact latencies), L2 banks, DRAM
bandwidth saturation, shared-memory bank conflicts, clock scaling, config validation."""
import json

import numpy as np
import pytest

from simt_sim import memory as M
from simt_sim.builder import KernelBuilder
from simt_sim.config import GTX590, GTX680, ConfigError, PRESETS, preset
from simt_sim.device import Device, SimulationError
from simt_sim.stats import KernelStats
from simt_helpers import TINY, launch

FAST_ALU = TINY.with_(alu_lanes_per_scheduler=32.0)  # one ALU warp instruction per cycle


def load_pattern_kernel(stride_words, width=1, same_address=False, space="global"):
    """Every lane loads `width` words at src + lane * stride_words * 4 (or all at src)."""
    b = KernelBuilder(f"load_s{stride_words}_w{width}")
    src = b.param("src")
    lane = b.s2r("laneid")
    off = b.mov(0) if same_address else b.imul(lane, 4 * stride_words)
    b.ld(space, b.iadd(src, off), width=width)
    return b.build()


def mem_counts(prog, block=32, config=TINY, n_words=32 * 32 * 4):
    st, _, _ = launch(prog, block=block, config=config, inputs={"src": np.zeros(n_words, np.uint32)})
    return st.total("mem_transactions"), st.total("mem_sectors"), st.total("replays")


@pytest.mark.parametrize("stride, width, same, block, expect", [
    # (transactions, sectors, replays)
    (1, 1, False, 32, (1, 4, 0)),     # 32 lanes x 4 B = 128 B: one line, 4 sectors, no replay
    (2, 1, False, 32, (2, 8, 1)),     # 256 B span: 2 lines; every 32-B sector holds 4 used words
    (32, 1, False, 32, (32, 32, 31)),  # one 128-B line per lane: 32 transactions, 31 replays
    (1, 1, True, 32, (1, 1, 0)),      # all lanes on one word: 1 transaction, 1 sector
    (4, 4, False, 32, (4, 16, 3)),    # float4: 32 x 16 B = 512 B = 4 lines, 16 sectors
    (1, 1, False, 8, (1, 1, 0)),      # partial warp of 8 threads: 32 B, one sector
])
def test_301_coalescing_fermi_l1(stride, width, same, block, expect):
    assert mem_counts(load_pattern_kernel(stride, width, same), block=block) == expect


def test_302_coalescing_kepler_global_bypasses_l1():
    # GK104 does not cache global loads in L1: requests go to L2 as 32-B sectors. 128 B -> 4
    # sector transactions, but one 128-B line -> no replay.
    cfg = GTX680.with_(n_sm=1)
    assert mem_counts(load_pattern_kernel(1), config=cfg) == (4, 4, 0)
    # read-only path: 32-B texture lines
    assert mem_counts(load_pattern_kernel(1, space="ro"), config=cfg) == (4, 4, 0)


def test_303_naive_coalescer_agrees():
    rng = np.random.default_rng(1)
    for _ in range(20):
        idx = rng.integers(0, 512, 32)
        prog = KernelBuilder("gather")
        src = prog.param("src")
        tab = prog.param("idx")
        lane = prog.s2r("laneid")
        k = prog.ld("global", prog.imad(lane, 4, tab))
        prog.ld("global", prog.imad(k, 4, src))
        p = prog.build()
        st, dev, a = launch(p, inputs={"src": np.zeros(512, np.uint32), "idx": idx.astype(np.uint32)})
        lines = M.naive_coalesce([a["src"] + 4 * int(i) for i in idx], 4, 128)
        sectors = M.naive_coalesce([a["src"] + 4 * int(i) for i in idx], 4, 32)
        # the index load itself is 1 line / 4 sectors
        assert st.total("mem_transactions") == 1 + len(lines)
        assert st.total("mem_sectors") == 4 + len(sectors)


def test_304_misaligned_vector_access_is_an_error():
    b = KernelBuilder("mis_v4")
    b.ld("global", b.iadd(b.param("src"), 8), width=4)  # 16-byte access at an 8-byte offset
    with pytest.raises(SimulationError, match=r"misaligned address.*access of 16 bytes"):
        launch(b.build(), inputs={"src": np.zeros(64, np.uint32)})


def test_305_l1_lru_hit_miss_sequence():
    # L1: 2 sets x 2 ways x 128 B. Lines k = 0, 2, 4 (relative to a 256-B aligned base) all map to
    # set 0. Sequence 0 2 0 4 2 0:
    #   0 miss | 2 miss | 0 hit | 4 miss, evicts 2 (LRU) | 2 miss, evicts 0 | 0 miss, evicts 4
    # -> 6 accesses, 1 hit, 5 misses
    cfg = TINY.with_(l1_bytes=512, l1_ways=2)
    b = KernelBuilder("lru")
    src = b.param("src")
    for k in (0, 2, 0, 4, 2, 0):
        b.ld("global", src, offset=128 * k)
    st, _, _ = launch(b.build(), block=1, config=cfg, inputs={"src": np.zeros(256, np.uint32)})
    assert (st.memory["l1_accesses"], st.memory["l1_hits"], st.memory["l1_misses"]) == (6, 1, 5)


def _latency_kernel(probe_offset=0):
    """t1 - t0 spans one dependent ALU op and the load of [src + probe_offset]."""
    b = KernelBuilder("latency")
    a = b.param("src")
    v = b.ld("global", a)  # memory holds 0, so u == a
    u = b.iadd(v, a)
    t0 = b.s2r("clock")  # issues 1 cycle after u
    w = b.ld("global", u, offset=probe_offset)  # waits for u: issues at u + alu_latency
    x = b.iadd(w, 0)  # waits for the load
    t1 = b.s2r("clock")  # 1 cycle after x
    out = b.param("out")
    b.st("global", out, t0)
    b.st("global", out, t1, offset=4)
    return b.build()


def test_306_exact_l1_hit_latency():
    st, dev, a = launch(_latency_kernel(), block=1, config=FAST_ALU, out_words=2,
                        inputs={"src": np.zeros(32, np.uint32)})
    t0, t1 = dev.download(a["out"], 2, np.int32)
    # t0 = u + 1; second load issues at u + 18 and hits L1 (45): x issues at u + 63; t1 = u + 64
    assert t1 - t0 == FAST_ALU.alu_latency + FAST_ALU.l1_hit_latency == 63


def test_307_exact_l2_hit_and_dram_latency():
    cfg = FAST_ALU
    dev = Device(cfg)
    src = dev.upload(np.zeros(64, np.uint32))  # two 128-B lines
    out = dev.malloc(8)
    prog = _latency_kernel(probe_offset=128)  # the timed load reads the next 128-B line
    dev.launch(prog, 1, 1, {"src": src, "out": out})
    # second launch: L1 was flushed at the launch boundary, both lines are still in L2; the first
    # load refills L1 with line 0 only, so the timed load of line 1 misses L1 and hits L2
    st = dev.launch(prog, 1, 1, {"src": src, "out": out})
    t0, t1 = dev.download(out, 2, np.int32)
    assert st.memory["l2_hits"] >= 1
    assert t1 - t0 == cfg.alu_latency + cfg.l2_hit_latency == 18 + 310
    # a cold DRAM access (first launch, first load): L2 round trip 310 + DRAM latency 200 DRAM clocks
    # (= 200 * 1215 / 853.5 = 284.7 core cycles) + 128 B / 22.48 B per core cycle per channel (5.7)
    der = cfg.derived()
    dram_load = cfg.l2_hit_latency + der["dram_latency"] + 128 / der["dram_bytes_per_core_cycle_per_channel"]
    assert dram_load == pytest.approx(600.4, abs=0.1)


def test_308_l2_bank_mapping_and_queueing():
    banks, sets, ways, line = 4, 8, 2, 128
    l2 = M.new_cache(banks, sets, ways)
    tag = l2.tag
    bank_free = np.zeros(banks)
    dram_free = np.zeros(2)
    ctr = np.zeros(M.N_MEM_COUNTERS, np.int64)
    fctr = np.zeros(M.N_MEM_FCOUNTERS)
    hit, service = 100.0, 4.0 / 32  # bank cycles per byte: 4 cycles per 32-B sector

    def access(addr, t):
        return M.l2_access(l2, bank_free, dram_free, addr, 4, True, False, t, 0, line, hit,
                           service, 256, 32.0, 50.0, ctr, fctr)
    # writes do not fetch, so completion = bank start + hit latency; a 4-B write holds its bank
    # for one 32-B sector (4 cycles)
    assert access(0 * line, 0.0) == 100.0  # line 0 -> bank 0
    assert access(1 * line, 0.0) == 100.0  # line 1 -> bank 1: no queueing
    assert access(4 * line, 0.0) == 104.0  # line 4 -> bank 0 again: waits one service time
    assert access(8 * line, 0.0) == 108.0  # line 8 -> bank 0: waits two
    assert tag[0, 1, :].tolist().count(4) == 1  # line 4 sits in bank 0, set (4 // 4) % 8 = 1


def _stream_kernel(n_iter, unroll=4):
    b = KernelBuilder("stream")
    src = b.param("src")
    n_threads = b.param("n_threads")
    tid = b.global_thread_id()
    stride = b.shl(n_threads, 2)
    addr = b.imad(tid, 4, src)
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, n_iter)):
        vals = []
        for _ in range(unroll):  # independent loads into distinct registers stay in flight together
            vals.append(b.ld("global", addr))
            b.iadd(addr, stride, out=addr)
        for v in vals:
            b.iadd(acc, v, out=acc)
        b.iadd(i, 1, out=i)
    b.st("global", b.imad(tid, 4, b.param("out")), acc)
    return b.build()


def _run_stream(cfg, blocks=48, threads=256, n_iter=32):
    prog = _stream_kernel(n_iter)
    n_threads = blocks * threads
    words = n_threads * n_iter * 4
    dev = Device(cfg)
    src = dev.upload(np.ones(words, np.uint32))
    out = dev.malloc(4 * n_threads)
    st = dev.launch(prog, blocks, threads, {"src": src, "n_threads": n_threads, "out": out})
    assert np.all(dev.download(out, n_threads) == 4 * n_iter)
    return st


# Little's law: 134.9 B/cycle x ~600 cycles latency = 81 KB must be in flight. The preset's 32 MSHRs
# per SM cap a streaming kernel well below peak (as on hardware); with 512 per SM the
# misses in flight are limited by the warps (8 SMs x 48 warps x 4 loads x 128 B = 192 KB).
STREAM_CFG = GTX590.with_(n_sm=8, mshrs_per_sm=512, l2_bytes=96 * 1024)


def test_309_streaming_kernel_saturates_dram_bandwidth():
    st = _run_stream(STREAM_CFG)
    peak = STREAM_CFG.derived()["peak_dram_bytes_per_core_cycle"]  # 192 B x 853.5 / 1215 = 134.9
    achieved = st.memory["dram_read_bytes"] / st.cycles
    # one wave of 48 blocks x 256 threads x 32 iterations x 4 loads x 4 B = 6 MB, each byte read once
    assert st.memory["dram_read_bytes"] == 48 * 256 * 32 * 4 * 4
    assert achieved == pytest.approx(peak, rel=0.05)
    assert st.dram_utilization == pytest.approx(1.0, rel=0.05)


@pytest.mark.parametrize("stride, expect_degree", [(1, 1), (2, 2), (32, 32), (0, 1)])
def test_310_shared_bank_conflicts(stride, expect_degree):
    b = KernelBuilder(f"smem_s{stride}")
    sh = b.shared(32 * 32 * 4)
    lane = b.s2r("laneid")
    b.ld("shared", b.imul(lane, 4 * stride), offset=sh)  # stride 0: every lane reads one word (broadcast)
    st, _, _ = launch(b.build())
    # 32 banks of 4-byte words: stride s puts gcd-many lanes... stride 2 -> 2 words per bank,
    # stride 32 -> all 32 lanes in bank 0; broadcast of one word costs nothing extra
    assert st.memory["shared_bank_conflicts"] == expect_degree - 1
    assert st.total("replays") == expect_degree - 1


def test_311_atomic_serialization_latency():
    b = KernelBuilder("atom_lat")
    b.atom("global", "add", b.param("cell"), 1)
    prog = b.build()
    one, _, _ = launch(prog, block=1, inputs={"cell": np.zeros(1, np.int32)})
    warp, dev, a = launch(prog, block=32, inputs={"cell": np.zeros(1, np.int32)})
    assert dev.download(a["cell"], 1, np.int32)[0] == 32
    assert warp.memory["atomic_conflicts"] == 31 and one.memory["atomic_conflicts"] == 0
    # the 31 extra same-address operations serialize at the L2 atomic unit, 2 L2 clocks each
    assert warp.cycles - one.cycles == 31 * TINY.l2_atomic_cycles


def _alu_kernel():
    b = KernelBuilder("alu_bound")
    regs = [b.mov(k) for k in range(4)]
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, 200)):
        for r in regs:
            b.ffma(r, 1.0001, r, out=r)
        b.iadd(i, 1, out=i)
    return b.build()


def test_312_clock_scaling_alu_and_streaming():
    base = GTX590.with_(n_sm=2)
    prog = _alu_kernel()

    def time_s(cfg):
        return Device(cfg).launch(prog, 8, 256).time_s
    t = time_s(base)
    # pure ALU: +20% core clock -> 1.2x performance; +20% memory clock -> no change
    assert t / time_s(base.with_(core_mhz=base.core_mhz * 1.2)) == pytest.approx(1.2, abs=0.01)
    assert t / time_s(base.with_(dram_mhz=base.dram_mhz * 1.2)) == pytest.approx(1.0, abs=0.01)
    # streaming: the reverse (bandwidth-bound; the DRAM latency also shrinks with its clock)
    ts = _run_stream(STREAM_CFG).time_s
    gain_mem = ts / _run_stream(STREAM_CFG.with_(dram_mhz=STREAM_CFG.dram_mhz * 1.2)).time_s
    gain_core = ts / _run_stream(STREAM_CFG.with_(core_mhz=STREAM_CFG.core_mhz * 1.2)).time_s
    assert gain_mem == pytest.approx(1.2, abs=0.04)
    assert gain_core == pytest.approx(1.0, abs=0.04)


def test_313_config_validation_and_serialization():
    with pytest.raises(ConfigError, match="n_sm must be a positive integer"):
        GTX590.with_(n_sm=0)
    with pytest.raises(ConfigError, match="power-of-two number of sets"):
        GTX590.with_(l1_bytes=3 * 128 * 6)
    with pytest.raises(ConfigError, match="policy must be one of"):
        GTX590.with_(policy="random")
    with pytest.raises(ConfigError, match="unknown GPUConfig fields"):
        GTX590.with_(l3_bytes=1)
    with pytest.raises(ConfigError, match="core_mhz must be a positive number"):
        GTX590.with_(core_mhz=float("nan"))
    with pytest.raises(ConfigError, match="unknown GPU preset"):
        preset("GTX9090")
    for cfg in PRESETS.values():
        assert type(cfg).from_dict(json.loads(cfg.to_json())) == cfg
    st, _, _ = launch(load_pattern_kernel(1), inputs={"src": np.zeros(64, np.uint32)})
    d = json.loads(st.to_json())
    assert d["config"]["name"] == "tiny" and d["metrics"]["sectors_per_request"] == 4.0
    assert KernelStats.from_dict(d).to_dict() == d


def test_314_preset_peak_bandwidths():
    # DRAM peaks from the specifications: bus bytes x transfers per DRAM clock x clock
    expect = {"GT540M": 28.8, "GTX590": 163.9, "GTX680": 192.3, "H100": 3352.3}
    for name, gbps in expect.items():
        assert PRESETS[name].derived()["peak_dram_gbps"] == pytest.approx(gbps, rel=0.001)


def _tag_stage_kernel(stride_words):
    """Each lane loads src + lane * stride_words * 4 twice: a warm-up load (fills L1), then, after a
    barrier, the timed one between two clock reads (t1 - t0 = the load's latency + 2)."""
    b = KernelBuilder(f"tag_stage_s{stride_words}")
    src, out = b.param("src"), b.param("out")
    lane = b.s2r("laneid")
    addr = b.imad(lane, 4 * stride_words, src)
    b.iadd(b.ld("global", addr), 0)  # waits for the warm-up load
    b.barrier()
    t0 = b.s2r("clock")
    w = b.ld("global", addr)  # issues 1 cycle after t0: L1 hits
    b.iadd(w, 0)  # issues when the load's registers are ready
    t1 = b.s2r("clock")  # 1 cycle after that
    tid = b.s2r("tid")
    b.st("global", b.imad(tid, 8, out), t0)
    b.st("global", b.imad(tid, 8, out), t1, offset=4)
    return b.build()


def test_315_exact_l1_tag_stage_timing():
    from simt_sim.config import H100
    cfg = H100.with_(n_sm=1)

    def run(stride_words, threads):
        dev = Device(cfg)
        src = dev.upload(np.zeros(32 * 32 * 2, np.uint32))
        out = dev.malloc(8 * threads)
        st = dev.launch(_tag_stage_kernel(stride_words), 1, threads, {"src": src, "out": out})
        t = dev.download(out, 2 * threads, np.int32).reshape(-1, 2)
        return st, t[::32, 1] - t[::32, 0]  # lane 0 of each warp

    # one warp, 32 lanes on 32 distinct 128-B lines: the load issues at L = t0 + 1, its last line
    # enters the L1 at L + 31 x 2.28 = L + 70.68 and hits (36): done at L + 106.68, registers ready
    # at L + 107, the iadd issues then and t1 one cycle later: t1 - t0 = 1 + 107 + 1 = 109
    st, dt = run(32, 32)
    assert dt.tolist() == [109]
    # 2 loads x 32 lines + 2 stores x 2 lines (32 lanes x 8 B of t0 / t1 = 256 B)
    assert st.memory["l1_tag_lookups"] == 2 * 32 + 2 * 2
    assert st.memory["l1_tag_wait_cycles"] == 0.0
    # one line (32 consecutive words): 1 + 36 + 1 = 38
    st, dt = run(1, 32)
    assert dt.tolist() == [38] and st.memory["l1_tag_lookups"] == 2 * 1 + 2 * 2
    # two warps on two schedulers, both loads issued in the same cycle (after the launch and after
    # the barrier): the SM's one tag stage takes warp 0's 32 lines first, so warp 1's request waits
    # 32 cycles, twice (warm-up and timed load): 64 wait cycles; its timed load takes 109 + 32
    st, dt = run(32, 64)
    assert dt.tolist() == [109, 141]
    assert st.memory["l1_tag_wait_cycles"] == 64.0 and st.memory["l1_tag_lookups"] == 4 * 32 + 2 * 4
    # the Fermi/Kepler presets have no tag stage: nothing looked up, nothing waited
    st, _, _ = launch(load_pattern_kernel(32), inputs={"src": np.zeros(32 * 32, np.uint32)})
    assert st.memory["l1_tag_lookups"] == 0 and st.memory["l1_tag_wait_cycles"] == 0.0


def _data_stage_kernel(words):
    """The active lanes (lane_mask) of each warp load the same `words` words at src twice: a warm-up
    load, then, after a barrier, the timed one between two clock reads (t1 - t0 = latency + 2)."""
    b = KernelBuilder(f"data_stage_w{words}")
    src, out = b.param("src"), b.param("out")
    lane = b.s2r("laneid")
    on = b.isetp("ne", b.and_(b.shr(b.param("lane_mask"), lane), 1), 0)
    v = b.ld("global", src, width=words, guard=on)
    b.iadd(v if words == 1 else v[0], 0)  # waits for the warm-up load
    b.barrier()
    t0 = b.s2r("clock")
    w = b.ld("global", src, width=words, guard=on)  # issues 1 cycle after t0: an L1 hit
    b.iadd(w if words == 1 else w[0], 0)
    t1 = b.s2r("clock")
    tid = b.s2r("tid")
    b.st("global", b.imad(tid, 8, out), t0)
    b.st("global", b.imad(tid, 8, out), t1, offset=4)
    return b.build()


def test_316_exact_l1_data_stage_timing():
    from simt_sim.config import H100

    # the data stage as one resource with the tag stage (the pipelined stage, the Hopper presets' own: test_317)
    def run(words, mask, threads, cfg=H100.with_(n_sm=1, l1_data_stage_pipelined=False)):
        dev = Device(cfg)
        src = dev.upload(np.zeros(64, np.uint32))
        out = dev.malloc(8 * threads)
        st = dev.launch(_data_stage_kernel(words), 1, threads, {"src": src, "out": out, "lane_mask": mask})
        t = dev.download(out, 2 * threads, np.int32).reshape(-1, 2)
        return st, (t[::32, 1] - t[::32, 0]).tolist()  # lane 0 of each warp

    # one warp, every lane on the same word (one line, one sector): a 4-B load is the tag stage's
    # 1 + 36 (hit) + 1 = 38, as in test_315; the stage is busy 1 cycle per load (1 line, 1 word) and
    # 2 per store (32 lanes x 8 B apart = 2 lines): 2 x 1 + 2 x 2 = 6
    st, dt = run(1, 0xFFFFFFFF, 32)
    assert dt == [38] and st.memory["l1_stage_busy_cycles"] == 6.0
    # 16 B: the data arrive 4 (vector) + 2 per further quarter-warp with an active lane later:
    # 4 quarters 38 + 4 + 3 x 2 = 48; the loads hold the stage 4 cycles each (4 words): 2 x 4 + 4 = 12
    st, dt = run(4, 0xFFFFFFFF, 32)
    assert dt == [48] and st.memory["l1_stage_busy_cycles"] == 12.0
    assert run(4, 0x000000FF, 32)[1] == [38 + 4]  # lanes 0-7: one quarter
    assert run(4, 0x0000FFFF, 32)[1] == [38 + 4 + 2]  # two quarters
    assert run(4, 0x01010101, 32)[1] == [38 + 4 + 3 * 2]  # one lane in each quarter: four
    # 8 B: groups of 16 lanes (half-warps); 2 words per load: 2 x 2 + 4 = 8
    st, dt = run(2, 0xFFFFFFFF, 32)
    assert dt == [38 + 4 + 2] and st.memory["l1_stage_busy_cycles"] == 8.0
    assert run(2, 0x0000FFFF, 32)[1] == [38 + 4]
    # two warps on two schedulers issue their loads in the same cycle: warp 1's waits for warp 0's
    # 4 cycles at the warm-up and at the timed load (8 wait cycles); one active lane costs the same 4
    st, dt = run(4, 0xFFFFFFFF, 64)
    assert dt == [48, 52] and st.memory["l1_tag_wait_cycles"] == 8.0
    assert run(4, 0x00000001, 64)[1] == [42, 46]
    # without the data stage a 16-B load times as a 4-B one, the tag stage's one line: 38, 39
    assert run(4, 0xFFFFFFFF, 64, H100.with_(n_sm=1, l1_load_cycles_per_word=0.0, l1_vector_load_latency=0.0,
                                             l1_load_group_latency=0.0, l1_data_stage_pipelined=False))[1] == [38, 39]
    # a 16-B store of every lane to one line holds the stage for its one tag line, not 4 words
    b = KernelBuilder("store16")
    b.st("global", b.param("dst"), b.vreg(4))
    dev = Device(H100.with_(n_sm=1, l1_data_stage_pipelined=False))
    st = dev.launch(b.build(), 1, 32, {"dst": dev.malloc(16)})
    assert st.memory["l1_stage_busy_cycles"] == 1.0 and st.memory["l1_tag_lookups"] == 1
    for knob in ("l1_load_cycles_per_word", "l1_vector_load_latency", "l1_load_group_latency",
                 "l1_data_stage_pipelined"):
        with pytest.raises(ConfigError, match="need the L1 tag stage"):
            GTX590.with_(**{knob: 1.0 if knob != "l1_data_stage_pipelined" else True})


def test_319_exact_l1_bank_conflicts():
    """l1_bank_conflicts: a request holds the L1 stage max(T(lines), bank wavefronts, words), T(k) =
    min(k / 2, 1 + k / 4), a bank wavefront being one of the distinct words in its busiest bank (word
    index mod 32); its k-th line reaches the cache at max(its wavefront x 2.28, k / 4). The counter
    l1_data_wavefronts (max(wavefronts, words) per request) is kept in both modes."""
    from simt_sim.config import H100

    def run(stride_words, threads, banks):
        dev = Device(H100.with_(n_sm=1, l1_bank_conflicts=banks))
        src = dev.upload(np.zeros(32 * 33 * 2, np.uint32))
        out = dev.malloc(8 * threads)
        st = dev.launch(_tag_stage_kernel(stride_words), 1, threads, {"src": src, "out": out})
        t = dev.download(out, 2 * threads, np.int32).reshape(-1, 2)
        m = st.memory
        return (t[::32, 1] - t[::32, 0]).tolist(), m["l1_stage_busy_cycles"], m["l1_data_wavefronts"], m["l1_tag_wait_cycles"]

    # lane l at word 32 l: 32 lines, every word in bank 0, 32 wavefronts: the same as a cycle per line
    # (test_315: 109; 2 loads x 32 + 2 stores x 2 lines = 68 busy). The stores' words 2 l (and 2 l + 1):
    # lanes l and l + 16 share a bank, 2 wavefronts each: 2 x 32 + 2 x 2 = 68 wavefronts
    assert run(32, 32, True) == run(32, 32, False) == ([109], 68.0, 68, 0.0)
    # lane l at word 33 l: 32 lines (33 l / 32 = l), banks l: one wavefront. The load holds the stage
    # T(32) = min(16, 1 + 8) = 9 cycles, its last line enters at 31 / 4 = 7.75 and hits (36): done at
    # L + 43.75, ready at L + 44, t1 - t0 = 1 + 44 + 1 = 46; busy 2 x 9 + 2 stores x max(T(2) = 1, 2) = 22;
    # wavefronts 2 x 1 + 2 x 2 = 6. A cycle per line: 109, 68, and the same 6 counted
    assert run(33, 32, True) == ([46], 22.0, 6, 0.0)
    assert run(33, 32, False) == ([109], 68.0, 6, 0.0)
    # two warps on two schedulers: warp 1's loads wait 9 cycles each behind warp 0's (warm-up and timed:
    # 18) and one of its stores 1 behind warp 0's: [46, 46 + 9]
    assert run(33, 64, True) == ([46, 55], 44.0, 12, 19.0)
    # with the data stage pipelined the bank model is refused (it times one stage)
    with pytest.raises(ConfigError, match="l1_bank_conflicts needs the L1 tag stage"):
        H100.with_(l1_bank_conflicts=True, l1_data_stage_pipelined=True)
    with pytest.raises(ConfigError, match="l1_bank_conflicts needs the L1 tag stage"):
        GTX590.with_(l1_bank_conflicts=True)


def test_318_exact_scheduler_load_latency():
    """l1_sched_load_latency: a load arrives that much later per load of its own scheduler in flight
    beyond the first l1_sched_load_free (1), at most l1_sched_load_max. One scheduler, k warps each
    loading one word twice (warm-up, timed): in each round the i-th load finds i in flight."""
    from simt_sim.config import H100

    def run(warps, **kw):
        dev = Device(H100.with_(n_sm=1, n_schedulers=1, **kw))
        src = dev.upload(np.zeros(64, np.uint32))
        out = dev.malloc(8 * 32 * warps)
        st = dev.launch(_tag_stage_kernel(0), 1, 32 * warps, {"src": src, "out": out})
        t = dev.download(out, 2 * 32 * warps, np.int32).reshape(-1, 2)
        return sorted((t[::32, 1] - t[::32, 0]).tolist()), st.memory["sched_load_delay_cycles"]

    on = {"l1_sched_load_latency": 2.07, "l1_sched_load_max": 17.0}
    assert run(2, **on) == run(2) and run(2, **on)[1] == 0.0  # 0 and 1 in flight: free
    # 3 warps: the third load of each round finds 2 in flight, 2.07 later: 2 rounds x 2.07
    assert run(3, **on)[1] == pytest.approx(2 * 2.07)
    # 4 warps: 0 + 0 + 2.07 + 4.14 a round; capped at 3: 0 + 0 + 2.07 + 3
    assert run(4, **on)[1] == pytest.approx(2 * (2.07 + 4.14))
    assert run(4, l1_sched_load_latency=2.07, l1_sched_load_max=3.0)[1] == pytest.approx(2 * (2.07 + 3.0))
    assert run(4)[1] == 0.0  # off (the presets)
    # the latest timed load is later by at most its own delay: 44 -> 47 (3 warps), 47 -> 52 (4)
    assert run(3)[0][-1] == 44 and run(3, **on)[0][-1] == 47
    assert run(4)[0][-1] == 47 and run(4, **on)[0][-1] == 52
    # the schedulers keep apart: the H100's four, 1 / 2 warps each with 4-, 8- and 16-B loads, wait for
    # nothing; 3 each: the third warp of every scheduler finds 2 in flight at both loads (4 x 2 x 2.07)
    for words in (1, 2, 4):
        for warps, delay in ((4, 0.0), (8, 0.0), (12, 4 * 2 * 2.07)):
            dev = Device(H100.with_(n_sm=1, **on))
            st = dev.launch(_data_stage_kernel(words), 1, 32 * warps, {"src": dev.upload(np.zeros(64, np.uint32)),
                                                                      "out": dev.malloc(8 * 32 * warps),
                                                                      "lane_mask": 0xFFFFFFFF})
            assert st.memory["sched_load_delay_cycles"] == pytest.approx(delay), (words, warps)
    with pytest.raises(ConfigError, match="l1_sched_load_latency needs the L1 tag stage"):
        GTX590.with_(l1_sched_load_latency=2.0)


def test_317_exact_pipelined_l1_data_stage():
    """With l1_data_stage_pipelined the data stage has its own queue after the tag stage: a request's
    tag lookups hold the tag stage only, and a load waits in the data stage behind earlier data."""
    from simt_sim.config import H100

    def run(words, mask, threads, pipelined):
        dev = Device(H100.with_(n_sm=1, l1_data_stage_pipelined=pipelined))
        src = dev.upload(np.zeros(64, np.uint32))
        out = dev.malloc(8 * threads)
        st = dev.launch(_data_stage_kernel(words), 1, threads, {"src": src, "out": out, "lane_mask": mask})
        t = dev.download(out, 2 * threads, np.int32).reshape(-1, 2)
        return st.memory, (t[::32, 1] - t[::32, 0]).tolist()

    # one warp: nothing waits, so the latencies are test_316's (38 for 4 B, 48 for 16 B), but the tag
    # stage is busy only for the lines: 16-B loads 2 x 1 + stores 2 x 2 = 6 (one stage: 12); the data
    # stage 2 loads x 4 words = 8
    m, dt = run(4, 0xFFFFFFFF, 32, True)
    assert dt == [48] and (m["l1_stage_busy_cycles"], m["l1_data_busy_cycles"]) == (6.0, 8.0)
    m, dt = run(1, 0xFFFFFFFF, 32, True)
    assert dt == [38] and (m["l1_stage_busy_cycles"], m["l1_data_busy_cycles"]) == (6.0, 2.0)
    # two warps' 16-B loads in one cycle: warp 1 waits 1 cycle for warp 0's one tag line, then 3 more in
    # the data stage for the rest of warp 0's 4 words (4 in all, as in one stage: [48, 52]); warm-up and
    # timed load: tag waits 2 x 1, data waits 2 x 3; one stage: tag waits 2 x 4, no data wait
    m, dt = run(4, 0xFFFFFFFF, 64, True)
    assert dt == [48, 52] and (m["l1_tag_wait_cycles"], m["l1_data_wait_cycles"]) == (2.0, 6.0)
    m, dt = run(4, 0xFFFFFFFF, 64, False)
    assert dt == [48, 52] and (m["l1_tag_wait_cycles"], m["l1_data_wait_cycles"]) == (8.0, 0.0)
    # the data stage's busy time is counted in both modes: 4 loads x 4 words = 16
    assert m["l1_data_busy_cycles"] == 16.0 and m["l1_stage_busy_cycles"] == 4 * 4 + 2 * 2 * 2
