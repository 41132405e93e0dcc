"""SIMT semantics: divergence and reconvergence, loops, break/continue/exit, votes, barriers,
atomics, scheduling order, exact latencies, occupancy, grids larger than the machine,
reconvergence PCs, functional vs timing mode, determinism, bad programs and inputs."""
import numpy as np
import pytest

from simt_sim import isa
from simt_sim.builder import KernelBuilder
from simt_sim.config import GTX590, ConfigError
from simt_sim.device import Device, LaunchError, SimulationError
from simt_sim.program import immediate_postdominators
from simt_helpers import TINY, launch, out_array


def store_per_thread(b, value):
    """out[gtid] = value"""
    out = b.param("out")
    tid = b.global_thread_id()
    addr = b.imad(tid, 4, out)
    b.st("global", addr, value)


def test_201_if_else_divergence_exact_efficiency():
    b = KernelBuilder("ifelse")
    lane = b.s2r("laneid")
    x = b.mov(0)
    with b.if_(b.isetp("lt", lane, 8)):
        for _ in range(3):
            b.iadd(x, 1, out=x)
    with b.else_():
        for _ in range(5):
            b.iadd(x, 10, out=x)
    prog = b.build()
    st, _, _ = launch(prog)
    # s2r, mov, isetp, @!p bra                 4 instructions x 32 lanes
    # then: 3 iadd + bra END                   4 x 8 lanes
    # else: 5 iadd                             5 x 24 lanes
    # exit                                     1 x 32 lanes
    # warp insts = 4 + 4 + 5 + 1 = 14; lanes = 128 + 32 + 120 + 32 = 312; eff = 312 / (14 * 32)
    assert st.total("warp_insts") == 14
    assert st.total("thread_insts") == 312
    assert st.warp_execution_efficiency == pytest.approx(312 / 448)
    assert st.total("divergent_branches") == 1
    assert st.active_lane_histogram["other"][8] == 4 and st.active_lane_histogram["other"][24] == 5


def test_202_nested_divergence_results_and_counts():
    b = KernelBuilder("nested")
    lane = b.s2r("laneid")
    v = b.mov(0)
    with b.if_(b.isetp("lt", lane, 16)):
        with b.if_(b.isetp("lt", lane, 8)):
            b.mov(1, out=v)
        with b.else_():
            b.mov(2, out=v)
    with b.else_():
        b.mov(3, out=v)
    store_per_thread(b, v)
    prog = b.build()
    st, dev, a = launch(prog, out_words=32)
    expect = np.where(np.arange(32) < 8, 1, np.where(np.arange(32) < 16, 2, 3))
    assert np.array_equal(out_array(dev, a, 32), expect)
    assert st.total("divergent_branches") == 2  # outer split 16/16, inner split 8/8
    # all lanes reconverge: the final exit runs with 32 lanes
    assert st.active_lane_histogram["other"][32] >= 1


def test_203_loop_with_per_lane_trip_counts_exact_issue_count():
    b = KernelBuilder("trips")
    lane = b.s2r("laneid")
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, lane)):  # lane L iterates L times
        b.iadd(acc, i, out=acc)
        b.iadd(i, 1, out=i)
    store_per_thread(b, acc)
    prog = b.build()
    st, dev, a = launch(prog, out_words=32)
    assert np.array_equal(out_array(dev, a, 32), [L * (L - 1) // 2 for L in range(32)])
    # prologue: s2r, mov, mov, ssy = 4
    # loop test (isetp + bra) runs for k = 0..31 (lane k leaves at check k; lane 31 at check 31): 64
    # body (iadd, iadd, bra back) for k = 0..30: 93
    # epilogue: ldparam, s2r gtid, imad, st, exit = 5           total 4 + 64 + 93 + 5 = 166
    assert st.total("warp_insts") == 166
    # lanes: 4*32 + sum_k 2*(32-k) + sum_{k<31} 3*(31-k) + 5*32 = 128 + 1056 + 1488 + 160
    assert st.total("thread_insts") == 128 + 1056 + 1488 + 160


def test_204_break_and_continue():
    b = KernelBuilder("brkcont")
    lane = b.s2r("laneid")
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, 10)):
        b.iadd(i, 1, out=i)
        with b.scope():
            odd = b.and_(b.iadd(i, lane), 1)
            b.continue_(guard=b.isetp("ne", odd, 0))  # skip when (i + lane) is odd
            with b.if_(b.isetp("gt", i, b.iadd(lane, 3))):
                b.break_()  # leave once i > lane + 3
            b.iadd(acc, i, out=acc)
    store_per_thread(b, acc)
    prog = b.build()
    _, dev, a = launch(prog, out_words=32)

    def ref(lane):
        acc = i = 0
        while i < 10:
            i += 1
            if (i + lane) & 1:
                continue
            if i > lane + 3:
                break
            acc += i
        return acc
    assert list(out_array(dev, a, 32)) == [ref(L) for L in range(32)]


def test_205_exit_inside_loop():
    b = KernelBuilder("exitloop")
    lane = b.s2r("laneid")
    out = b.param("out")
    addr = b.imad(lane, 4, out)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, 8)):
        b.exit(guard=b.isetp("eq", i, b.and_(lane, 3)))  # lane L exits at i == L % 4
        b.iadd(i, 1, out=i)
        b.st("global", addr, i)
    b.mov(100, out=i)
    b.st("global", addr, i)  # nobody gets here: every lane exits with i <= 3
    prog = b.build()
    st, dev, a = launch(prog, out_words=32)
    got = out_array(dev, a, 32)
    # lane L stored i = 1..L%4 before exiting; lanes with L%4 == 0 never stored (0 from memory)
    assert list(got) == [L % 4 for L in range(32)]
    assert st.active_lane_histogram["other"][32] >= 1


def test_206_votes_and_ballot_count_active_lanes_only():
    b = KernelBuilder("votes")
    lane = b.s2r("laneid")
    v = b.mov(0)
    with b.if_(b.isetp("lt", lane, 8)):
        odd = b.isetp("ne", b.and_(lane, 1), 0)
        bal = b.ballot(odd)
        all_small = b.vote_all(b.isetp("lt", lane, 8))  # true for the 8 active lanes
        any_big = b.vote_any(b.isetp("ge", lane, 8))  # no active lane is >= 8
        b.iadd(bal, b.sel(all_small, 1000, 0), out=v)
        b.iadd(v, b.sel(any_big, 1, 0), out=v)
    store_per_thread(b, v)
    prog = b.build()
    _, dev, a = launch(prog, out_words=32)
    got = out_array(dev, a, 32, np.uint32)
    # ballot of odd lanes among lanes 0..7 = 0b10101010 = 0xAA; + 1000 from vote.all; + 0 from vote.any
    assert list(got[:8]) == [0xAA + 1000] * 8 and not got[8:].any()


def test_207_shuffle_and_popc():
    b = KernelBuilder("shfl")
    lane = b.s2r("laneid")
    x = b.imul(lane, 3)
    down = b.shfl_down(x, 1)  # lane 31 keeps its own value
    xr = b.shfl_xor(x, 16)
    pc = b.popc(b.s2r("lanemask_lt"))  # = lane
    v = b.iadd(b.iadd(down, b.imul(xr, 1000)), b.imul(pc, 1000000))
    store_per_thread(b, v)
    _, dev, a = launch(b.build(), out_words=32)
    L = np.arange(32)
    expect = np.where(L < 31, 3 * (L + 1), 3 * 31) + 1000 * 3 * (L ^ 16) + 1000000 * L
    assert np.array_equal(out_array(dev, a, 32), expect)


def test_208_barrier_with_divergent_warps():
    b = KernelBuilder("barrier")
    tid = b.s2r("tid")
    lane = b.s2r("laneid")
    warp = b.s2r("warpid")
    sh = b.shared(64 * 4)
    saddr = b.shl(tid, 2)
    with b.if_(b.isetp("eq", warp, 0)):
        # warp 0 is slow (a loop) and diverged at the barrier: only lanes < 16 reach it here
        i = b.mov(0)
        with b.while_(lambda: b.isetp("lt", i, 50)):
            b.iadd(i, 1, out=i)
        b.st("shared", saddr, b.iadd(tid, 7), offset=sh)
        with b.if_(b.isetp("lt", lane, 16)):
            b.barrier()
    with b.else_():
        b.barrier()
    other = b.xor(tid, 32)  # warp 1 reads what warp 0 wrote, and vice versa
    v = b.ld("shared", b.shl(other, 2), offset=sh)
    store_per_thread(b, v)
    prog = b.build()
    _, dev, a = launch(prog, block=64, out_words=64)
    got = out_array(dev, a, 64)
    # warp 1 sees warp 0's values (tid 0..31 -> tid + 7); warp 0 reads warp 1's slots: warp 1
    # never wrote, so 0. Fermi counts warps at a barrier: warp 0 arriving with 16 lanes counts.
    assert list(got[32:]) == [t + 7 for t in range(32)]
    assert not got[:32].any()


ATOM_CASES = [
    # op, value, compare, initial, expected old values by lane, final
    ("add", 1, None, 0, list(range(32)), 32),  # lanes serialize in lane order: old = 0, 1, ..., 31
    ("inc", 4, None, 0, [k % 5 for k in range(32)], 32 % 5),  # inc wraps to 0 after reaching 4
    ("max", None, None, 0, None, 31),
    ("exch", None, None, 99, [99] + list(range(31)), 31),
    ("cas", None, 0, 0, [0] + [1] * 31, 1),  # only lane 0 sees the compare value 0 and writes 1
]


@pytest.mark.parametrize("space", ["global", "shared"])
@pytest.mark.parametrize("case", ATOM_CASES, ids=[c[0] for c in ATOM_CASES])
def test_209_atomics_exact_old_values(space, case):
    op, value, compare, initial, expected_old, final = case
    b = KernelBuilder("atom")
    lane = b.s2r("laneid")
    cell = b.param("cell")
    if space == "shared":
        sh = b.shared(4)
        cell = b.mov(sh)
        b.st("shared", cell, b.mov(initial), guard=b.isetp("eq", lane, 0))
        b.barrier()
    val = b.mov(value) if value is not None else (b.iadd(lane, 1) if op == "cas" else lane)
    old = b.atom(space, op, cell, val, compare=compare)
    store_per_thread(b, old)
    if space == "shared":
        b.barrier()
        b.st("global", b.param("cell"), b.ld("shared", cell), guard=b.isetp("eq", lane, 0))
    prog = b.build()
    st, dev, a = launch(prog, out_words=32, inputs={"cell": np.array([initial], np.int32)})
    olds = out_array(dev, a, 32)
    if expected_old is not None:
        assert list(olds) == expected_old
    assert dev.download(a["cell"], 1, np.int32)[0] == final
    assert st.memory["atomics"] == 32 and st.memory["atomic_conflicts"] == 31  # 32 lanes, 1 address


def _order_kernel():
    b = KernelBuilder("order")
    warp = b.s2r("warpid")
    out = b.param("out")
    t0 = b.s2r("clock")
    x = b.mov(1)
    y = b.mov(2)  # independent ALU work
    t1 = b.s2r("clock")
    base = b.imad(warp, 8, out)
    b.st("global", base, t0)
    b.st("global", base, t1, offset=4)
    return b.build()


def test_210_lrr_vs_gto_issue_order():
    prog = _order_kernel()
    cfg = TINY.with_(alu_lanes_per_scheduler=32.0)  # one ALU instruction per cycle
    clocks = {}
    for policy in ("lrr", "gto"):
        _, dev, a = launch(prog, block=64, out_words=4, config=cfg.with_(policy=policy))
        clocks[policy] = out_array(dev, a, 4).reshape(2, 2)
    # GTO: warp 0 issues s2r, ldparam, s2r, mov, mov, s2r back to back before warp 1 starts, so
    # warp 1's first clock read comes after warp 0's last one.
    gto = clocks["gto"]
    assert gto[1, 0] > gto[0, 1]
    # LRR alternates warps every cycle: warp 1 reads the clock one cycle after warp 0.
    lrr = clocks["lrr"]
    assert lrr[1, 0] == lrr[0, 0] + 1 and lrr[1, 0] < lrr[0, 1]


def test_211_exact_cycles_dependent_and_independent_alu():
    n, lat = 10, TINY.alu_latency  # 18 cycles on the Fermi preset
    b = KernelBuilder("chain")
    r = b.reg()
    for _ in range(n):
        b.iadd(r, 1, out=r)
    st, _, _ = launch(b.build())
    # issue at 0, 18, ..., 162; the last result is ready at 162 + 18 = 180 = n * latency
    assert st.cycles == n * lat
    b = KernelBuilder("independent")
    regs = [b.reg() for _ in range(n)]
    for r in regs:
        b.iadd(r, 1, out=r)
    st, _, _ = launch(b.build())
    # a 16-lane pipeline takes a warp every 2 cycles: issue at 0, 2, ..., 18; done at 18 + 18 = 36
    assert st.cycles == 2 * (n - 1) + lat


def test_212_occupancy_limits():
    # Fermi: 256 threads x 32 regs = 8 warps x 1024 regs = 8192 regs/block -> 32768 / 8192 = 4 blocks
    occ = GTX590.occupancy(256, 32, 0)
    assert occ["blocks_per_sm"] == 4 and occ["limiter"] == "registers"
    # 6000 B shared, rounded to 6016 B -> 16384 // 6016 = 2 blocks
    occ = GTX590.occupancy(128, 10, 6000)
    assert occ["blocks_per_sm"] == 2 and occ["limiter"] == "shared"
    # 48 warps / 8 warps per block = 6 blocks (8 allowed by the block limit)
    occ = GTX590.occupancy(256, 16, 0)
    assert occ["blocks_per_sm"] == 6 and occ["limiter"] == "warps"
    with pytest.raises(ConfigError, match="does not fit"):
        GTX590.occupancy(1024, 63, 0)  # 32 warps x 2048 regs = 65536 > 32768


def test_213_resident_blocks_follow_occupancy():
    b = KernelBuilder("resident")
    sm = b.s2r("smid")
    regs = [b.mov(k) for k in range(40)]  # 41+ registers per thread
    acc = b.mov(0)
    for r in regs:
        b.iadd(acc, r, out=acc)
    store_per_thread(b, b.iadd(acc, sm))
    prog = b.build()
    cfg = GTX590.with_(n_sm=1)
    occ = cfg.occupancy(256, prog.n_regs, 0)
    st, dev, a = launch(prog, grid=12, block=256, config=cfg, out_words=12 * 256)
    assert st.occupancy["blocks_per_sm"] == occ["blocks_per_sm"] < 6
    # resident warps never exceed the register limit
    assert st.engine["resident_warp_cycles"] <= st.cycles * occ["blocks_per_sm"] * 8
    assert np.all(out_array(dev, a, 12 * 256) == sum(range(40)))


def test_214_grid_larger_than_machine():
    b = KernelBuilder("big_grid")
    tid = b.global_thread_id()
    store_per_thread(b, b.imul(tid, 2))
    cfg = TINY.with_(n_sm=2, max_blocks_per_sm=2)
    st, dev, a = launch(b.build(), grid=100, block=64, config=cfg, out_words=6400)
    assert np.array_equal(out_array(dev, a, 6400), 2 * np.arange(6400))
    # per warp: s2r gtid, imul, ldparam, s2r gtid, imad, st, exit = 7; 100 blocks x 2 warps
    assert st.total("warp_insts") == 100 * 2 * 7


def test_215_reconvergence_pcs_match_postdominators():
    b = KernelBuilder("cfg")
    lane = b.s2r("laneid")
    x = b.mov(0)
    with b.if_(b.isetp("lt", lane, 5)):
        with b.if_(b.isetp("lt", lane, 2)):
            b.iadd(x, 1, out=x)
        with b.else_():
            b.iadd(x, 2, out=x)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, lane)):
        with b.if_(b.isetp("eq", b.and_(i, 1), 0)):
            b.iadd(x, i, out=x)
        b.iadd(i, 1, out=i)
    prog = b.build()
    ipdom = immediate_postdominators(prog.code)
    branches = [pc for pc, row in enumerate(prog.code) if row[isa.F_OP] == isa.OP_BRA and row[isa.F_GUARD] >= 0]
    assert len(branches) == 4
    for pc in branches:
        assert prog.code[pc, isa.F_RECONV] == ipdom[pc], prog.disassemble()


def _mixed_kernel():
    b = KernelBuilder("mixed")
    tid = b.global_thread_id()
    lane = b.s2r("laneid")
    src = b.param("src")
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, b.and_(lane, 7))):
        v = b.ld("global", b.imad(b.and_(b.iadd(tid, i), 255), 4, src))
        b.iadd(acc, v, out=acc)
        b.iadd(i, 1, out=i)
    f = b.i2f(acc)
    b.ffma(f, 0.25, f, out=f)
    cnt = b.param("counter")
    old = b.atom("global", "add", cnt, 1)
    store_per_thread(b, b.iadd(b.f2i(f), b.imul(old, 0)))
    return b.build()


def test_216_functional_and_timing_modes_agree():
    prog = _mixed_kernel()
    inputs = {"src": np.arange(256, dtype=np.int32) * 3, "counter": np.zeros(1, np.int32)}
    cfg = GTX590.with_(n_sm=2)
    st_t, dev_t, a_t = launch(prog, grid=8, block=128, config=cfg, out_words=1024, inputs=inputs)
    st_f, dev_f, a_f = launch(prog, grid=8, block=128, config=cfg, out_words=1024, inputs=inputs, timing=False)
    assert np.array_equal(out_array(dev_t, a_t, 1024), out_array(dev_f, a_f, 1024))
    assert st_t.architectural() == st_f.architectural()
    assert st_t.cycles > st_f.cycles  # timing mode models latency


def test_217_determinism():
    prog = _mixed_kernel()
    inputs = {"src": np.arange(256, dtype=np.int32), "counter": np.zeros(1, np.int32)}
    runs = [launch(prog, grid=8, block=128, config=GTX590.with_(n_sm=2), out_words=1024, inputs=inputs)[0].to_dict()
            for _ in range(2)]
    for r in runs:
        r["engine"].pop("wall_s")
    assert runs[0] == runs[1]


def test_218_registers_start_at_zero():
    b = KernelBuilder("zero")
    r = b.reg()  # never written
    store_per_thread(b, r)
    _, dev, a = launch(b.build(), out_words=32)
    assert not out_array(dev, a, 32).any()


def test_219_memory_faults_name_kernel_pc_warp_lane_address():
    b = KernelBuilder("faulty")
    lane = b.s2r("laneid")
    addr = b.imad(lane, 4, 1 << 24)  # far past the end of memory for lanes >= 0
    b.ld("global", addr)
    with pytest.raises(SimulationError) as e:
        launch(b.build())
    msg = str(e.value)
    # pc 0 s2r, 1 mov (the immediate operand c), 2 imad, 3 ld.global
    assert "'faulty'" in msg and "address out of range" in msg and "pc 3 (ld.global)" in msg
    assert "lane 0" in msg and "address 0x1000000" in msg and "warp slot 0" in msg
    b = KernelBuilder("misaligned")
    b.ld("global", b.mov(258))
    with pytest.raises(SimulationError, match=r"misaligned address .*address 0x102 \(access of 4 bytes\)"):
        launch(b.build())
    b = KernelBuilder("null")
    b.ld("global", b.mov(0))
    with pytest.raises(SimulationError, match="address out of range"):
        launch(b.build())


def test_220_simt_stack_overflow():
    b = KernelBuilder("deep")
    lane = b.s2r("laneid")
    x = b.mov(0)

    def nest(level):
        if level == 6:
            b.iadd(x, 1, out=x)
            return
        with b.if_(b.isetp("lt", b.and_(lane, 1 << level), 1)):
            nest(level + 1)
        b.iadd(x, level, out=x)  # gives every level its own reconvergence point
    nest(0)
    prog = b.build()
    # each diverging level turns the top entry into its reconvergence entry and pushes one path:
    # 6 levels need 1 + 6 = 7 entries
    launch(prog, config=TINY.with_(simt_stack_depth=7))
    with pytest.raises(SimulationError, match="stack overflow .*depth 4"):
        launch(prog, config=TINY.with_(simt_stack_depth=4))


def test_221_invalid_launches():
    b = KernelBuilder("k")
    b.mov(1)
    prog = b.build()
    dev = Device(TINY)
    with pytest.raises(LaunchError, match="grid must be a positive integer"):
        dev.launch(prog, 0, 32)
    with pytest.raises(LaunchError, match="block must be 1..1024"):
        dev.launch(prog, 1, 2000)
    with pytest.raises(LaunchError, match="missing"):
        b2 = KernelBuilder("p")
        b2.param("x")
        dev.launch(b2.build(), 1, 32, {})
    b3 = KernelBuilder("fat")
    regs = [b3.mov(k) for k in range(70)]
    acc = b3.mov(0)
    for r in regs:
        b3.iadd(acc, r, out=acc)
    with pytest.raises(LaunchError, match="needs 71 registers per thread; GTX590 allows at most 63"):
        Device(GTX590).launch(b3.build(), 1, 32)


def test_222_hung_kernel_watchdog_dumps_warps():
    b = KernelBuilder("spin")
    with b.loop():
        b.nop()
    with pytest.raises(SimulationError) as e:
        launch(b.build(), block=64, max_cycles=5000)
    msg = str(e.value)
    assert "'spin'" in msg and "max_cycles exceeded" in msg
    assert "warp 0: block 0, pc" in msg and "mask 0xffffffff" in msg and "warp 1:" in msg


@pytest.mark.parametrize("interval", [1, 16])
def test_223_warp_state_samples_cover_resident_warp_cycles(interval):
    # every resident warp is in exactly one state each cycle, so the sampled warp-state cycles
    # add up to the (exactly counted) resident warp-cycles, up to sampling error
    prog = _mixed_kernel()
    dev = Device(GTX590.with_(n_sm=2), state_sample_interval=interval)
    src = dev.upload(np.arange(256, dtype=np.int32))
    cnt = dev.upload(np.zeros(1, np.int32))
    out = dev.malloc(4 * 1024)
    st = dev.launch(prog, 8, 128, {"src": src, "counter": cnt, "out": out})
    sampled = sum(sum(v.values()) for v in st.warp_states.values())
    assert sampled == pytest.approx(st.engine["resident_warp_cycles"], rel=0.05 if interval > 1 else 0.01)
    # scheduler-cycle states are exact: n_sm x n_schedulers x cycles (each scheduler, every cycle)
    # (up to the last issue slot of each scheduler, which may end one cycle past the kernel)
    assert sum(st.scheduler_states.values()) == pytest.approx(2 * 2 * st.cycles, abs=4)


def test_225_grid_samples_agree_with_sampling_every_visit():
    # samples fall on a grid of state_sample_interval cycles (a stalled scheduler is woken for
    # them), so the breakdown at 16 is the breakdown at 1 up to sampling error. Sampling at every
    # visit that issued nothing (the rule before) over-weighted stalls: `selected` was 0.1% at 16
    # against 2.0% at 1 on this launch's predecessor. Here (bench kernel, GTX680 on 2 SMs, 32 x 256):
    # selected 3.6%, memory 73.9%, scoreboard 21.3% at interval 1
    from simt_sim.bench import bench_kernel
    from simt_sim.config import preset
    shares = {}
    for interval in (1, 16):
        dev = Device(preset("GTX680").with_(n_sm=2), state_sample_interval=interval)
        table = dev.upload(np.arange(1 << 16, dtype=np.uint32) * np.uint32(2654435761))
        out = dev.malloc(4 * 32 * 256)
        st = dev.launch(bench_kernel(False), 32, 256, {"table": table, "out": out, "mask": (1 << 16) - 1})
        tot = {}
        for per_region in st.warp_states.values():
            for k, v in per_region.items():
                tot[k] = tot.get(k, 0) + v
        shares[interval] = {k: v / sum(tot.values()) for k, v in tot.items()}
    assert shares[1]["selected"] == pytest.approx(0.036, abs=0.0005)
    assert shares[1]["memory"] == pytest.approx(0.739, abs=0.0005)
    for k, v in shares[1].items():
        assert shares[16][k] == pytest.approx(v, abs=0.003), k


def test_226_grid_samples_hold_while_a_scheduler_waits_at_a_barrier():
    # every warp but warp 1 waits at a barrier while warp 1 (scheduler 1 of 2) loops over loads, so
    # scheduler 0 has nothing that can change before the barrier releases (no next event): it samples
    # once and sleeps, and that sample must hold until the release. The barrier share at 16 then
    # equals the share at 1 (in exact per-cycle counting the barrier wait of warps 0, 2 and 3 is
    # almost all of their lives: 3 of the 4 warps' cycles, less their few instructions)
    b = KernelBuilder("late_warp")
    warp = b.s2r("warpid")
    src = b.param("src")
    acc = b.mov(0)
    with b.if_(b.isetp("eq", warp, 1)):
        i = b.mov(0)
        with b.while_(lambda: b.isetp("lt", i, 40)):
            b.iadd(acc, b.ld("global", b.imad(b.and_(b.imul(i, 37), 255), 4, src)), out=acc)
            b.iadd(i, 1, out=i)
    b.barrier()
    store_per_thread(b, acc)
    prog = b.build()
    shares = {}
    for interval in (1, 16):
        dev = Device(GTX590.with_(n_sm=1), state_sample_interval=interval)
        src_a = dev.upload(np.arange(256, dtype=np.int32))
        out = dev.malloc(4 * 128)
        st = dev.launch(prog, 1, 128, {"src": src_a, "out": out})
        tot = {}
        for per_region in st.warp_states.values():
            for k, v in per_region.items():
                tot[k] = tot.get(k, 0) + v
        assert sum(tot.values()) == pytest.approx(st.engine["resident_warp_cycles"], rel=0.02)
        shares[interval] = {k: v / sum(tot.values()) for k, v in tot.items()}
    assert 0.70 < shares[1]["barrier"] < 0.75
    for k, v in shares[1].items():
        assert shares[16][k] == pytest.approx(v, abs=0.01), k


def test_224_every_policy_gives_the_same_architectural_results():
    # scheduling changes timing, never results: LRR, GTO and two-level (active set of 2 warps)
    prog = _mixed_kernel()
    inputs = {"src": np.arange(256, dtype=np.int32), "counter": np.zeros(1, np.int32)}
    outs, cycles, archs = [], [], []
    for policy in ("lrr", "gto", "two_level"):
        cfg = GTX590.with_(n_sm=1, policy=policy, two_level_active=2)
        st, dev, a = launch(prog, grid=4, block=256, config=cfg, out_words=1024, inputs=inputs)
        outs.append(out_array(dev, a, 1024))
        cycles.append(st.cycles)
        archs.append(st.architectural())
    assert all(np.array_equal(outs[0], o) for o in outs[1:]) and archs[0] == archs[1] == archs[2]
    assert len(set(cycles)) > 1  # but the policies do schedule differently
