"""Exact timing-mode tests of the engine features no other test pins down: dual issue (GTX680,
GT540M), issue_interval = 2 (issue slots and replays), the two-level scheduler's active set,
the read-only path through L1 (ro_via_l1), the L2 clock domain (l2_mhz), the no-progress
watchdog and the pc-range error, the timing of nop, and unknown opcodes. Expected cycle counts
are derived in the comments from docs/engine.md, docs/memory.md and docs/presets.md.

Machine: T1 = the one-SM, one-scheduler TINY of simt_helpers (GTX590 latencies: ALU 18, L1 hit
45, L2 hit 310) with 32 ALU lanes, so an ALU instruction's initiation interval is 1 cycle."""
import numpy as np
import pytest

from simt_sim import isa, naive
from simt_sim.builder import KernelBuilder
from simt_sim.config import GT540M, GTX680
from simt_sim.device import Device, SimulationError
from simt_sim.program import Program, ProgramError
from simt_helpers import TINY, launch, out_array

T1 = TINY.with_(alu_lanes_per_scheduler=32.0)


def independent_adds(n, n_regs):
    """n iadds r = r + 1 over n_regs registers in turn (a register is rewritten every n_regs
    instructions, far more than the ALU latency apart at these rates), then exit."""
    b = KernelBuilder(f"indep{n}")
    regs = [b.reg() for _ in range(n_regs)]
    for i in range(n):
        b.iadd(regs[i % n_regs], 1, out=regs[i % n_regs])
    return b.build()


# ---- dual issue ------------------------------------------------------------------------------------------------
def test_2301_gtx680_dual_issues_two_independent_alu_instructions_per_slot():
    # GTX680: 48 ALU lanes per scheduler -> interval 32/48 = 2/3 cycle; issue_interval 1, dual issue.
    # The unit accepts while unit_free < cycle + 1 and each issue adds 2/3:
    #   cycle 0: free 0 -> issue (2/3) -> dual (4/3);  cycle 1: 4/3 < 2 -> issue (2), 2 < 2 fails
    #   cycle 2: issue (8/3), dual (10/3);             cycle 3: issue (4) ...
    # so instruction i issues at cycle floor(2i / 3): 3 per 2 cycles, pairs at even cycles.
    # 12 iadds: the last (i = 11) at cycle 7, the exit (control: never the second of a pair) at 8;
    # cycles = last result = 7 + alu_latency 9 = 16; 4 pairs (cycles 0, 2, 4, 6)
    st, _, _ = launch(independent_adds(12, 12), config=GTX680.with_(n_sm=1))
    assert (st.cycles, st.engine["dual_issues"], st.engine["last_issue_cycle"]) == (16, 4, 8)
    assert st.total("warp_insts") == 13 and st.total("issue_slots") == 13
    # 60 iadds over 30 registers (a register recurs 30 instructions = 20 cycles > 9 later):
    # the last at floor(2 * 59 / 3) = 39, exit at 40, 20 pairs, cycles 39 + 9 = 48
    st, _, _ = launch(independent_adds(60, 30), config=GTX680.with_(n_sm=1))
    assert (st.cycles, st.engine["dual_issues"], st.engine["last_issue_cycle"]) == (48, 20, 40)


def test_2302_gtx680_never_pairs_dependent_instructions():
    # iadd r0; iadd r0 (reads the first's result): the second waits alu_latency 9 -> cycle 9,
    # exit at 10; cycles = 9 + 9 = 18; no pair
    st, _, _ = launch(independent_adds(2, 1), config=GTX680.with_(n_sm=1))
    assert (st.cycles, st.engine["dual_issues"], st.engine["last_issue_cycle"]) == (18, 0, 10)


def test_2303_gt540m_pairs_alu_instructions_up_to_its_alu_width():
    # GT540M (docs/presets.md): 24 ALU lanes per scheduler -> interval 32/24 = 4/3 cycle, i.e. at most
    # 0.75 warp instructions per cycle; issue_interval 2 with dual issue allows 2 per 2 cycles = 1 per
    # cycle. The ALU is the limit: one warp of independent adds runs at 4/3 cycles each, 3 every 4
    # cycles (one slot single, the next a pair). 120 iadds: about 160 cycles to the exit's issue,
    # at least 40 pairs. (Before the fix the engine restarted the unit at every slot, unit_free =
    # max(free, cycle) + 4/3, so a second ALU instruction never fitted: 2 cycles each, GTX590's rate.)
    # A slot whose unit is still busy moves the scheduler's next visit to the cycle the unit frees,
    # which can shift the pattern and add a few pairs; the rate stays the unit's 0.75.
    st, _, _ = launch(independent_adds(120, 30), config=GT540M.with_(n_sm=1))
    rate = 120 / st.engine["last_issue_cycle"]
    assert rate == pytest.approx(0.75, abs=0.01), st.engine
    assert 40 <= st.engine["dual_issues"] <= 45


# ---- issue_interval -----------------------------------------------------------------------------------------------
def test_2304_issue_interval_two_halves_the_issue_rate():
    # 10 independent iadds with a 1-cycle ALU interval: issue at 0, 1, ..., 9 (issue_interval 1)
    # or 0, 2, ..., 18 (issue_interval 2); cycles = last issue + alu_latency 18
    prog = independent_adds(10, 10)
    assert launch(prog, config=T1.with_(issue_interval=1))[0].cycles == 9 + 18
    assert launch(prog, config=T1.with_(issue_interval=2))[0].cycles == 18 + 18


@pytest.mark.parametrize("stride_words, interval, delta, replays", [(1, 1, 2, 0), (1, 2, 4, 0), (2, 1, 3, 1),
                                                                    (2, 2, 6, 1)])
def test_2305_replays_cost_issue_interval_cycles_each(stride_words, interval, delta, replays):
    # iadd t, addr (waits for the address); c0 = clock at X + I; ld at X + 2I: unit stride is one
    # 128-B line, stride 2 words two lines = 1 replay, and the scheduler is busy for
    # (1 + replays) * I cycles; c1 = clock at X + 2I + (1 + replays) I. c1 - c0 = (2 + replays) I
    b = KernelBuilder("replay")
    lane = b.s2r("laneid")
    addr = b.imad(lane, 4 * stride_words, b.param("src"))
    b.iadd(addr, 0)
    c0 = b.s2r("clock")
    v = b.ld("global", addr)
    c1 = b.s2r("clock")
    out = b.param("out")
    b.st("global", out, b.isub(c1, c0))
    b.st("global", out, v, offset=4)
    st, dev, a = launch(b.build(), config=T1.with_(issue_interval=interval), out_words=2,
                        inputs={"src": np.arange(64, dtype=np.int32)})
    # all lanes store v to one word: the highest lane wins, src[31 * stride]
    assert list(out_array(dev, a, 2)) == [delta, 31 * stride_words]
    assert st.total("replays") == replays


# ---- two-level scheduling ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("active, cycles", [(1, 240), (2, 131), (4, 75)])
def test_2306_two_level_active_set_size(active, cycles):
    # 4 warps on one scheduler, each a chain of 4 dependent iadds (18 cycles apart) and exit. A warp
    # waiting on an ALU result stays in the active set; only finishing (here) lets the next join.
    # active 4: warps interleave, warp w issues iadd k at 18k + w; the last (w 3, k 3) at 57,
    #   its result at 57 + 18 = 75.
    # active 1: warp 0 issues at 0, 18, 36, 54, exits at 55; warp 1 joins at the next visit, 56:
    #   a warp every 56 cycles; warp 3's last iadd at 3 * 56 + 54 = 222, result at 240.
    # active 2: warps 0, 1 at 18k, 18k + 1; at 55 warp 1 issues its last iadd (round-robin after
    #   warp 0), warp 0 exits at 56, warp 1 at 57 (warp 2 joins during that scan), so warps 2, 3
    #   issue at 58 + 18k, 59 + 18k: the last at 59 + 54 = 113, result at 131.
    b = KernelBuilder("chains")
    r = b.reg()
    for _ in range(4):
        b.iadd(r, 1, out=r)
    st, _, _ = launch(b.build(), block=128, config=T1.with_(policy="two_level", two_level_active=active))
    assert st.cycles == cycles


# ---- memory clock domains and paths ---------------------------------------------------------------------------------
def test_2307_ro_via_l1_reads_through_the_l1():
    # ld.global of one 128-B line, wait for it, c0; ld.ro of the same line; wait for it; c1.
    # ro_via_l1 (H100 style): the read-only path is the L1 with its 128-B lines: one transaction,
    # a hit on the line ld.global filled: c1 - c0 = 1 (ld.ro issues) + 45 (l1_hit_latency) + 1 = 47.
    # separate read-only cache (Fermi/Kepler): 32-B lines, 4 transactions (one per cycle), each a
    # read-only miss and an L2 hit (the L1 fill brought the sectors to L2): the last enters the
    # hierarchy 3 cycles after the first: c1 - c0 = 1 + 3 + 310 + 1 = 315
    def prog():
        b = KernelBuilder("ro_path")
        lane = b.s2r("laneid")
        addr = b.imad(lane, 4, b.param("src"))
        b.iadd(b.ld("global", addr), 0)
        c0 = b.s2r("clock")
        b.iadd(b.ld("ro", addr), 0)
        c1 = b.s2r("clock")
        b.st("global", b.param("out"), b.isub(c1, c0))
        return b.build()
    src = {"src": np.arange(32, dtype=np.int32)}
    st, dev, a = launch(prog(), config=T1.with_(ro_via_l1=True), out_words=1, inputs=src)
    assert out_array(dev, a, 1)[0] == 47
    assert (st.memory["ro_accesses"], st.memory["ro_hits"], st.memory["l1_accesses"]) == (1, 1, 1)
    assert st.total("mem_transactions") == 1 + 1 + 1  # ld.global, ld.ro, the 4-byte store
    st, dev, a = launch(prog(), config=T1.with_(ro_via_l1=False), out_words=1, inputs=src)
    assert out_array(dev, a, 1)[0] == 315
    assert (st.memory["ro_accesses"], st.memory["ro_misses"], st.memory["l2_hits"]) == (4, 4, 4)
    assert st.total("mem_transactions") == 1 + 4 + 1


@pytest.mark.parametrize("l2_mhz, cold, warm", [(None, 599, 312), (607.5, 909, 622), (2430.0, 444, 157)])
def test_2308_l2_clock_scales_the_l2_latency(l2_mhz, cold, warm):
    # a global load that bypasses L1 (l1_caches_global off): c0; ld; iadd on the result; c1:
    # c1 - c0 = 1 + ceil(latency) + 1 with the load issued 1 cycle after c0.
    # warm (second launch: L2 contents persist across launches): an L2 hit, 310 L2 clocks =
    #   310 * core / l2 core cycles: 310 (l2 on the core clock), 620 (half), 155 (double) -> 312, 622, 157.
    # cold: plus the DRAM part, unchanged by l2_mhz: 32 B / (192 / 6 B per DRAM clock * 853.5 / 1215)
    #   = 1.42 + 200 DRAM clocks = 284.71 core cycles; ceil(1 + 1.42 + 284.71 + 310) = 598 -> 599,
    #   ceil(1 + 1.42 + 284.71 + 620) = 908 -> 909, ceil(1 + 1.42 + 284.71 + 155) = 443 -> 444
    b = KernelBuilder("l2_latency")
    src = b.param("src")
    b.iadd(src, 0)
    c0 = b.s2r("clock")
    b.iadd(b.ld("global", src), 0)
    c1 = b.s2r("clock")
    b.st("global", b.param("out"), b.isub(c1, c0))
    prog = b.build()
    dev = Device(T1.with_(l1_caches_global=False, l2_mhz=l2_mhz))
    s, o = dev.upload(np.arange(8, dtype=np.int32)), dev.malloc(4)
    dev.launch(prog, 1, 32, {"src": s, "out": o})
    assert dev.download(o, 1, np.int32)[0] == cold
    st = dev.launch(prog, 1, 32, {"src": s, "out": o})
    assert dev.download(o, 1, np.int32)[0] == warm
    assert st.memory["l2_hits"] == 2  # the load and the store's sector


# ---- errors ---------------------------------------------------------------------------------------------------------
def test_2309_no_progress_watchdog_names_the_kernel_and_dumps_warps():
    # DRAM on the core clock with a 100000-cycle latency, no_progress_cycles 1000. ldparam src (0),
    # ldparam out (1), ld (18: src is ready after alu_latency 18; L1 bypassed: one 32-B sector, DRAM
    # service 32 B / 32 B per cycle = 1) completes at 18 + 1 + 100000 + 310 = 100329. Nothing can
    # issue before; the stalled scheduler is still woken for its warp-state samples, every 16 cycles
    # from cycle 0, and the first of them more than 1000 cycles after the last issue (18) is 1024
    b = KernelBuilder("stall")
    src, out = b.param("src"), b.param("out")
    b.st("global", out, b.ld("global", src))
    cfg = T1.with_(l1_caches_global=False, dram_mhz=1215.0, dram_latency=100000, no_progress_cycles=1000)
    with pytest.raises(SimulationError) as e:
        launch(b.build(), config=cfg, out_words=1, inputs={"src": np.arange(8, dtype=np.int32)})
    assert str(e.value) == (
        "kernel 'stall': watchdog: no instruction issued for no_progress_cycles at cycle 1024\n"
        "warp dump (slot: block, pc, active mask, waiting on):\n"
        "  warp 0: block 0, pc 3, mask 0xffffffff, ready at cycle 100329 (memory)")


def test_2310_pc_out_of_range_names_kernel_pc_warp_and_block():
    # mov r0 (cycle 0), mov r1 (1), bra 3 (2): both warps of the block, warp 0 first; the next pc 3
    # is past the 3-instruction program. (This error has no warp dump; only hangs have one.)
    rows = [isa.Instr(op="mov", d=0, b_imm=True, imm=1), isa.Instr(op="mov", d=1, b_imm=True, imm=2),
            isa.Instr(op="bra", target=3, reconv=3)]
    prog = Program("off_the_end", np.array([isa.encode(r) for r in rows], np.int32), n_regs=2, n_preds=1)
    with pytest.raises(SimulationError) as e:
        launch(prog, block=64, config=T1)
    assert str(e.value) == "kernel 'off_the_end': pc out of range at cycle 2, pc 3, warp slot 0 (block 0)"


def test_2311_exited_warps_release_a_barrier():
    # the engine's deadlock error needs every live warp of a block waiting at a barrier that does
    # not release; the barrier counts arrivals against *live* warps and is checked after every
    # issue, exits included, so it always releases. Here warp 1 exits while warp 0 waits.
    b = KernelBuilder("exit_then_bar")
    warp = b.s2r("warpid")
    b.exit(guard=b.isetp("eq", warp, 1))
    b.barrier()
    b.st("global", b.imad(b.s2r("laneid"), 4, b.param("out")), b.mov(5))
    st, dev, a = launch(b.build(), block=64, config=T1, out_words=32)
    assert list(out_array(dev, a, 32)) == [5] * 32


# ---- nop and unknown opcodes ------------------------------------------------------------------------------------------
def test_2312_nop_is_timed_as_an_alu_instruction():
    # isa.OPS: nop is unit alu, latency class alu. c0 = clock (X); four nops at X+1 .. X+4 (ALU
    # interval 1, nothing to wait for); c1 = clock at X+5. (Today the engine times nop as a control
    # instruction: branch_latency 4 between them, c1 - c0 = 1 + 4 * 4 = 17.)
    b = KernelBuilder("nops")
    out = b.param("out")
    c0 = b.s2r("clock")
    for _ in range(4):
        b.nop()
    c1 = b.s2r("clock")
    b.st("global", out, b.isub(c1, c0))
    st, dev, a = launch(b.build(), config=T1, out_words=1)
    assert out_array(dev, a, 1)[0] == 5


def test_2320_warpsync_holds_the_warps_next_issue():
    # warpsync is latency class sync: the warp's next instruction issues warpsync_latency cycles after it.
    # m = mov -1; x = m + 1 waits for m, so c0 = clock (X) finds m ready; warpsync m at X+1; c1 = clock
    # at X+1+L: c1 - c0 = 1 + L, L = 1 (the default: no wait beyond the issue) or 7 (the H100 preset's,
    # nvcc's stall count after WARPSYNC on sm_90)
    def gap(config):
        b = KernelBuilder("warpsync_gap")
        out = b.param("out")
        m = b.mov(-1)
        b.iadd(m, 1)
        c0 = b.s2r("clock")
        b.warpsync(m)
        c1 = b.s2r("clock")
        b.st("global", out, b.isub(c1, c0))
        st, dev, a = launch(b.build(), config=config, out_words=1)
        return int(out_array(dev, a, 1)[0])

    assert T1.warpsync_latency == 1 and gap(T1) == 2
    assert gap(T1.with_(warpsync_latency=7)) == 8
    from simt_sim.config import H100
    assert H100.warpsync_latency == 7


def _iadd_program():
    b = KernelBuilder("unknown_op")
    lane = b.s2r("laneid")
    b.st("global", b.imad(lane, 4, b.param("out")), b.iadd(lane, 1))
    return b.build()


def test_2313_unknown_opcode_rejected_by_validation_and_the_golden_model():
    # code 23 has no row (rows 22 sel, 30 fadd): the Program validator refuses it
    code = _iadd_program().code.copy()
    pc = int(np.flatnonzero(code[:, isa.F_OP] == isa.OP_IADD)[0])
    code[pc, isa.F_OP] = 23
    assert 23 not in isa.BY_CODE
    with pytest.raises(ProgramError, match=f"pc {pc}: unknown opcode 23"):
        Program("unknown_op", code, n_regs=8, n_preds=1, params=["out"])
    # a Program edited after validation: the golden model checks every row at launch
    prog = _iadd_program()
    prog.code[pc, isa.F_OP] = 23
    with pytest.raises(ValueError, match="unknown opcode 23"):
        naive.run(prog, T1, 1, 32, {"out": 256}, np.zeros(128, np.uint32))


def test_2314_unknown_opcode_rejected_at_launch():
    # a Program whose table was edited after validation must not run: today the engine's range
    # dispatch silently computes code 23 as vmaxmin (the catch-all branch of its range)
    prog = _iadd_program()
    pc = int(np.flatnonzero(prog.code[:, isa.F_OP] == isa.OP_IADD)[0])
    prog.code[pc, isa.F_OP] = 23
    with pytest.raises((ProgramError, SimulationError, ValueError)):
        launch(prog, config=T1, out_words=32)


def _branch_clock_delta(lanes_taking, config):
    """clock around `if (p) iadd`, where p is false (the bra over the body taken) in `lanes_taking`
    of the warp's 32 lanes: 0 none, 32 all, 16 half (divergent)."""
    b = KernelBuilder("branch_cost")
    out = b.param("out")
    lane = b.s2r("laneid")
    p = b.isetp("ge", lane, lanes_taking)  # true (body runs) where lane >= lanes_taking
    x = b.mov(0)
    c0 = b.s2r("clock")
    with b.if_(p):
        b.iadd(x, 1, out=x)
    c1 = b.s2r("clock")
    b.st("global", b.imad(lane, 4, out), b.isub(c1, c0))
    st, dev, a = launch(b.build(), config=config, out_words=32)
    return int(out_array(dev, a, 32)[31])


@pytest.mark.parametrize("lanes_taking, taken_extra, divergent_extra", [(0, 0, 0), (32, 16, 0), (16, 0, 26)])
def test_2315_taken_and_divergent_branch_latencies(lanes_taking, taken_extra, divergent_extra):
    # docs/engine.md: a warp's next issue after a bra is max(branch_latency, taken_branch_latency) when
    # every active lane jumps, max(branch_latency, divergent_branch_latency) when the bra splits the
    # warp, branch_latency otherwise (0 = branch_latency: every preset). With branch_latency 4:
    # taken_branch_latency 20 delays the jump by 20 - 4 = 16 cycles and nothing else;
    # divergent_branch_latency 30 delays the split by 30 - 4 = 26 and nothing else.
    base = _branch_clock_delta(lanes_taking, T1)
    assert _branch_clock_delta(lanes_taking, T1.with_(taken_branch_latency=20)) - base == taken_extra
    assert _branch_clock_delta(lanes_taking, T1.with_(divergent_branch_latency=30)) - base == divergent_extra
    # 0 means branch_latency: the default machine is the one with both set to it
    assert _branch_clock_delta(lanes_taking, T1.with_(taken_branch_latency=4, divergent_branch_latency=4)) == base


# ---- the per-instruction cycle profile ----------------------------------------------------------------------------
def test_2316_per_instruction_warp_cycles():
    """st.per_pc["warp_cycles"][pc]: each warp's cycles from its previous issue (or its launch) to its
    issue of pc, summed over warps; what ncu's per-instruction warp-state samples estimate."""
    prog = independent_adds(2, 1)  # iadd r0; iadd r0 (reads the first's result); exit
    cfg = T1.with_(issue_interval=1)
    # one warp: pc0 at cycle 0 (0 after its launch), pc1 waits the ALU latency: cycle 18 (18), exit at 19 (1)
    st, _, _ = launch(prog, config=cfg)
    assert list(st.per_pc["warp_cycles"]) == [0, 18, 1]
    assert st.engine["last_issue_cycle"] == 19 == sum(st.per_pc["warp_cycles"])
    # two warps on the one scheduler (GTO): w0 pc0 at 0, w1 pc0 at 1 (1 after launch), w0 pc1 at 18 (18),
    # w0 exit at 19 (the greedy warp: 1), w1 pc1 at 20 (19 after its pc0), w1 exit at 21 (1):
    # pc0 0 + 1, pc1 18 + 19, exit 1 + 1; the sum is the warps' last issues, 19 + 21
    st, _, _ = launch(prog, block=64, config=cfg)
    assert list(st.per_pc["warp_cycles"]) == [1, 37, 2]
    # functional mode has no time: the column stays zero
    st, _, _ = launch(prog, config=cfg, timing=False)
    assert list(st.per_pc["warp_cycles"]) == [0, 0, 0] and list(st.per_pc["warp_insts"]) == [1, 1, 1]


def test_2317_const_latency_times_ldparam():
    """ldparam (latency class const) is ready const_latency after its issue; 0 means alu_latency."""
    b = KernelBuilder("ldparam_then_add")
    x = b.param("x")
    b.iadd(x, 1, out=x)
    prog = b.build()
    cfg = T1.with_(issue_interval=1)
    # ldparam at 0, the dependent iadd at 0 + alu_latency 18, exit at 19; the launch ends with the
    # iadd's result at 18 + 18 = 36
    st, _, _ = launch(prog, config=cfg, args={"x": 5})
    assert (list(st.per_pc["warp_cycles"]), st.cycles) == ([0, 18, 1], 36)
    # const_latency 34 (the H100's dependent LDC, docs/hardware_correlation.md): iadd at 34, exit at 35,
    # result at 34 + 18 = 52
    st, _, _ = launch(prog, config=cfg.with_(const_latency=34), args={"x": 5})
    assert (list(st.per_pc["warp_cycles"]), st.cycles) == ([0, 34, 1], 52)


@pytest.mark.parametrize("lanes_taking", [0, 32, 16])
def test_2316_branch_issue_delay(lanes_taking):
    # branch_issue_delay D: a guarded bra issues no sooner than D cycles after its warp's previous
    # instruction (nvcc's control codes wait 11-13 cycles before most sm_90 branches). With alu_latency 4, in
    # `if (p) iadd` isetp p issues at t, mov at t+1, the clock read c0 at t+2 and the bra at t+4 (p
    # ready), 2 cycles after c0: D = 13 delays it to c0 + 13, 11 cycles more, whether the bra is
    # taken, not taken or divergent; D = 3 adds 1; D = 2 adds nothing (0: off, the default)
    cfg = T1.with_(alu_latency=4)
    base = _branch_clock_delta(lanes_taking, cfg)
    assert [_branch_clock_delta(lanes_taking, cfg.with_(branch_issue_delay=d)) - base for d in (2, 3, 13)] == [0, 1, 11]
