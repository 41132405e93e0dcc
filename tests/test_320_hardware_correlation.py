"""Hardware correlation: the same pointer-chase microbenchmarks that
experiments/h100_microbench.py ran on the device machine's GPUs (an H100 and an H200), simulated
on the matching preset; and the SIMT efficiency of while-while measured on the H100 with
per-warp active-lane counters (experiments/gpu_simt_correlation.py). The committed
measurements under results/h100/ are the expected values."""
import json
from pathlib import Path

import numpy as np
import pytest

from simt_sim.builder import KernelBuilder
from simt_sim.config import preset
from simt_sim.device import Device

RESULTS = Path(__file__).resolve().parents[1] / "results" / "h100"
MICROBENCH = sorted(RESULTS.glob("microbench_*.json"))


def chase_kernel(iters: int):
    """j = next[j] `iters` times to warm the caches, then timed `iters` more (clock before/after),
    like the CUDA kernel (one thread)."""
    b = KernelBuilder("chase")
    nxt = b.param("next")
    j = b.mov(0)
    clocks = []
    for phase in range(2):
        if phase == 1:
            clocks.append(b.s2r("clock"))
        i = b.mov(0)
        with b.while_(lambda: b.isetp("lt", i, iters)):
            with b.scope():
                addr = b.imad(j, 4, nxt)
                b.ld("global", addr, out=j)
            b.iadd(i, 1, out=i)
    t1 = b.s2r("clock")
    out = b.param("out")
    b.st("global", out, b.isub(t1, clocks[0]))
    b.st("global", out, j, offset=4)
    return b.build()


def simulated_cycles_per_load(cfg, n_words, stride_words, iters, seed=0):
    rng = np.random.default_rng(seed)
    n_lines = max(2, n_words // stride_words)
    idx = rng.permutation(n_lines) * stride_words
    nxt = np.zeros(n_lines * stride_words, np.uint32)
    nxt[idx] = np.roll(idx, -1)
    dev = Device(cfg)
    a = dev.upload(nxt)
    out = dev.malloc(8)
    dev.launch(chase_kernel(iters), 1, 1, {"next": a, "out": out})
    cycles = int(dev.download(out, 1)[0])
    return cycles / iters


@pytest.fixture(scope="module", params=MICROBENCH, ids=lambda p: p.stem)
def measured(request):
    return json.loads(request.param.read_text())


def _cfg(measured):
    return preset("H200" if "H200" in measured["device"] else "H100")


def test_321_l1_hit_latency(measured):
    cfg = _cfg(measured)
    sim = simulated_cycles_per_load(cfg, 4 * 1024, 32, 512)  # 16 KB: 128 lines, warm in L1
    # a dependent load + address imad per step on both; loop control overlaps on hardware but
    # not fully here, hence the loose bound
    assert sim == pytest.approx(measured["l1_hit_cycles"], rel=0.25)


def _l2_footprint():
    return json.loads((RESULTS / "l2_footprint_h200.json").read_text())


def test_322_l2_and_dram_latency(measured):
    # ld.global.cg on the GPU = global loads not cached in L1 here
    cfg = _cfg(measured).with_(l1_caches_global=False)
    # L2: 2048 lines (256 KB); the warm-up pass touches each once, the timed pass hits L2, as in the
    # footprint run on the GPU (287.7 cycles per load at 256 KB; test_329)
    l2 = simulated_cycles_per_load(cfg, 2048 * 32, 32, 2048)
    at_256k = next(r for r in _l2_footprint()["l2_footprint"] if r["footprint_kb"] == 256)["median_cycles"]
    assert l2 == pytest.approx(at_256k, rel=0.05)
    # DRAM: 64 MB, 512 K lines; each timed load touches a line never seen before
    dram = simulated_cycles_per_load(cfg, 16 << 20, 32, 512)
    assert dram == pytest.approx(measured["dram_cycles"], rel=0.15)


def test_329_l2_hit_latency_against_the_tables_size():
    """results/h100/l2_footprint_h200.json (`h100_microbench.py --l2-footprint` on the device machine's
    H200, GH100's L2): one thread chasing 128-B lines in random order, every line walked once before
    8192 timed loads. Every table from 256 KB to 24 MB costs the same 287.1-287.8 cycles per load (64 KB:
    283.7), so the presets' l2_hit_latency is their median 287.6 minus the chase's 4-cycle address imad,
    284; 32 and 40 MB cost more (454, 518: part of each SM's share of L2 no longer holds the
    table), 64 MB and more are DRAM (664.9-665.7, the H100's 665.7 of microbench_h100.json). The old
    recipe (`chase_cg`: 8192 warm loads, then 8192 timed ones that continue the cycle into lines not yet
    touched) gave 624.1 on the same machine: its 381.7 (H100) and 375.5 (H200) had DRAM loads in them."""
    fp = _l2_footprint()
    assert fp["device"] == "NVIDIA H200" and fp["timed_loads"] == 8192
    med = {r["footprint_kb"]: r["median_cycles"] for r in fp["l2_footprint"]}
    l2_sizes = [kb for kb in med if 256 <= kb <= 24 * 1024]
    assert len(l2_sizes) == 9 and all(287.0 <= med[kb] <= 287.9 for kb in l2_sizes)
    assert med[64] == pytest.approx(283.7, abs=0.05)
    assert 450 < med[32 * 1024] < med[40 * 1024] < 520
    assert all(664.5 <= med[kb] <= 666.0 for kb in (65536, 131072, 262144))
    assert fp["chase_cg_16mb_cycles"] == pytest.approx(624.1, abs=0.05)
    median_l2 = float(np.median([med[kb] for kb in l2_sizes]))
    for name in ("H100", "H200"):
        cfg = preset(name)
        assert cfg.l2_hit_latency == round(median_l2 - 4) == 284  # 287.58 - 4
        # DRAM: the total round trip as measured; the preset's DRAM clocks are the part beyond L2
        beyond = cfg.derived()["dram_latency"]
        assert cfg.l2_hit_latency + beyond + 4 == pytest.approx(665.7 if name == "H100" else 665.3, abs=0.5)


def test_323_peak_bandwidth_bounds_the_measured_one(measured):
    cfg = _cfg(measured)
    peak = cfg.derived()["peak_dram_gbps"]
    # a read-only streaming kernel reaches 85-95% of peak on HBM
    assert 0.8 * peak <= measured["dram_read_gbps"] <= peak


def test_324_simt_efficiency_matches_the_h100():
    """While-while on a real H100 (CUDA C port, same BVH, rays and traversal order) counted the
    active lanes of every inner-node step and every triangle test with __activemask(); the
    simulator's IPDOM-stack execution must give the same step and test efficiencies."""
    path = RESULTS / "simt_correlation.json"
    measured = json.loads(path.read_text())
    from simt_sim.device import Device
    from traversal_programs import depth_first as DF
    from traversal_programs.study import prepare

    prog = DF.build_kernel("while_while")
    ins = prog.instructions()
    pc_step = next(pc for pc, i in enumerate(ins) if i.op == "ld.ro.v4" and prog.regions[i.region] == "traversal"
                   and i.imm == 0)
    pc_test = next(pc for pc, i in enumerate(ins) if i.op == "ffma" and prog.regions[i.region] == "intersection")
    work = prepare("default", 128, 96, 1, 1)
    for g, m in measured["generations"].items():
        gen = work.rays(0, int(g))
        run = DF.trace(Device(preset("GTX680"), timing=False), "while_while", work.bvh, gen.rays, program=prog)
        w, t = run.stats.per_pc["warp_insts"], run.stats.per_pc["thread_insts"]
        assert m["same_triangle_fraction"] == 1.0  # the GPU's hits equal the reference's
        # warps stepping / testing, and their active lanes: identical on hardware and in the model
        assert (int(w[pc_step]), int(w[pc_test])) == (m["steps"], m["tests"])
        assert t[pc_step] / (32 * w[pc_step]) == pytest.approx(m["step_efficiency"], abs=1e-9)
        assert t[pc_test] / (32 * w[pc_test]) == pytest.approx(m["test_efficiency"], abs=1e-9)


def test_326_divergent_load_latency_in_the_h100_model():
    """The simulator side of experiments/l1_latency_bench.py: each lane chases its own pointer
    through an L1-resident table, a request touching k distinct 128-B lines of 32 / k consecutive
    lanes (4-B loads), 520 timed dependent loads per warp. The H100 preset's L1 tag stage looks up
    one line per SM cycle (l1_tag_cycles_per_line = 1) and a request's lines reach the cache
    2.28 cycles apart (l1_tag_line_spacing), both measured on the GPU (test_327)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import l1_latency_bench as LB

    def cycles(lines, warps, **cfg):
        return LB.simulate_one("H100", 4, lines, warps, "l1", iters=520, **cfg)

    # the chase loop as nvcc compiles it: 16 loads per back-edge branch (520 = 32 x 16 + 2 x 4)
    ins = [i.op for i in LB.chase_program(4, "l1", 520).instructions()]
    assert ins.count("ld.ro") == 2 * 16 + 2 * 4  # the warm-up and the timed pass
    # one warp: 36-cycle L1 hit + 2.28 per further line, rounded up to the cycle when the loaded
    # register is ready, + the address imad (4): 1 line -> 36 + 4 = 40; 8 lines -> ceil(36 + 7 x
    # 2.28 = 51.96) + 4 = 56; 32 lines -> ceil(36 + 31 x 2.28 = 106.68) + 4 = 111; the loop control
    # hides behind the chain, except with 1-line requests for the preset's taken branch (14 cycles,
    # measured): 26 cycles per 520-load span (0 with a taken branch at branch_latency, 4)
    assert [cycles(k, 1, taken_branch_latency=0) for k in (1, 8, 32)] == [40.0, 56.0, 111.0]
    assert [cycles(k, 1) * 520 for k in (1, 8, 32)] == [520 * 40 + 26, 520 * 56, 520 * 111]
    # 32 warps of 32-line requests: the SM's one tag stage, 32 x 32 lines = 1024 cycles per round
    # (the four schedulers' load/store units, a sector per cycle each, would allow 256)
    assert 1020 <= cycles(32, 32) <= 1026
    # without the tag stage (Fermi/Kepler presets have none) the schedulers' LSUs bound it: 8 warps
    # per scheduler x 32 sectors = 256 cycles per round
    no_stage = {"l1_load_cycles_per_word": 0.0, "l1_vector_load_latency": 0.0, "l1_load_group_latency": 0.0,
                "l1_data_stage_pipelined": False}
    assert 256 <= cycles(32, 32, l1_tag_cycles_per_line=0.0, **no_stage) <= 264
    # 32 warps of 1-line requests: neither issue (8 warps x (2 + 2 / 16) instructions = 17 cycles per
    # round) nor the tag stage (32 lines: 32 cycles) reaches the one warp's 40-cycle chain, so about
    # 41 under either policy (with a branch per load, as the simulated loop had before it was unrolled
    # like nvcc's, round robin was issue-bound at 48 and GTO 70.8)
    lrr, gto = cycles(1, 32, policy="lrr"), cycles(1, 32, policy="gto")
    assert 40 < lrr < 42 and 40 < gto < 42


def test_327_divergent_loads_measured_on_the_gpu():
    """experiments/l1_latency_bench.py on the device machine (results/h100/l1_latency_measured.json,
    an H200: the H100's GH100 SM and L1) against the H200 preset (l1_latency_simulated.json)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import l1_latency_bench as LB

    m = json.loads((RESULTS / "l1_latency_measured.json").read_text())
    s = json.loads((RESULTS / "l1_latency_simulated.json").read_text())
    assert m["device"] == "NVIDIA H200" and s["preset"] == "H200" and len(m["results"]) == len(s["results"]) == 80

    def gpu(width, lines, warps, path="l1"):
        return m["results"][LB.key(width, lines, warps, path)]["cycles_per_load_median"]

    def sim(width, lines, warps, path="l1"):
        return s["results"][LB.key(width, lines, warps, path)]["cycles_per_load_median"]

    # every SM got the block of 32 warps it was meant to
    assert all(r["warps_on_sm_min"] == r["warps_on_sm_max"] == r["warps_per_sm"] for r in m["results"].values())
    # the GPU's L1 serves one distinct 128-B line per SM cycle under load, whatever the sectors:
    # 32 warps x k lines per round (4-B loads: k sectors for k >= 4; 16-B loads: 4-32 sectors)
    for width, lines in ((4, 4), (4, 8), (4, 16), (4, 32), (16, 4), (16, 8), (16, 16), (16, 32)):
        assert gpu(width, lines, 32) == pytest.approx(32 * lines, rel=0.02)
    # ... and one warp's request takes about 2.3 cycles more per further line (39.8 -> 110.5 cycles):
    # the preset's l1_tag_line_spacing, (110.5 - 39.8) / 31 = 2.28
    assert (gpu(4, 32, 1) - gpu(4, 1, 1)) / 31 == pytest.approx(2.28, abs=0.01)
    # the simulator's L1 tag stage reproduces both: every L1 pattern with 4 or more lines per request
    # within 2% under load (32 warps per SM), and within 3 cycles for one warp alone
    for width, lines in ((4, 4), (4, 8), (4, 16), (4, 32), (16, 8), (16, 16), (16, 32)):
        assert sim(width, lines, 32) == pytest.approx(gpu(width, lines, 32), rel=0.02)
    for width, lines in ((4, 1), (4, 2), (4, 4), (4, 8), (4, 16), (4, 32)):
        assert abs(sim(width, lines, 1) - gpu(width, lines, 1)) <= 1.2
    # 16-B loads: one warp 3.5-4.2 cycles faster than the GPU whatever the lines (the GPU's 128-bit load
    # costs about 4 cycles more than its 4-B one; the model's L1 has one hit latency)
    for lines in (4, 8, 16, 32):
        assert -4.3 <= sim(16, lines, 1) - gpu(16, lines, 1) <= -3.4, lines
    # before the tag stage (one sector per scheduler per cycle) 32-line requests under load ran 3.9x
    # too fast (262 against 1024 cycles); now 1024
    assert sim(4, 32, 32) == pytest.approx(1024, rel=0.005)
    # known misses, kept visible: 16-B loads of 4 lines per request at 32 warps (sector-bound in the
    # model: 8 warps x 16 sectors per scheduler = 128 + latency, 144.8 against 130), 1-line requests at
    # 32 warps (41.1 against 49.1: the GPU queues more than the model's tag stage; test_326), and the
    # L2 path, where one SM with 1/132 of the L2 banks is up to 2.6x slower than all 132 SMs reading
    # the same 64 KB
    assert sim(16, 4, 32) / gpu(16, 4, 32) == pytest.approx(1.11, abs=0.03)
    assert sim(4, 1, 32) / gpu(4, 1, 32) == pytest.approx(0.84, abs=0.01)
    assert sim(4, 32, 32, "l2") / gpu(4, 32, 32, "l2") > 2.0
    # the committed simulation is what the simulator gives now (one warp, exact)
    assert LB.simulate_one("H200", 4, 8, 1, "l1") == sim(4, 8, 1) == 56.0


def test_328_block_launch_analysis_and_simulator_side():
    """experiments/block_launch_bench.py: its analysis on a hand-made schedule, the simulator side,
    which starts a block in the cycle after a slot frees (no block-launch latency is modelled), and
    the H100's measurement (results/h100/block_launch_measured.json, docs/hardware_correlation.md)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import numpy as np
    import block_launch_bench as LB

    # 2 SMs x 2 slots x 3 waves of 100-cycle blocks, each slot refilled 7 cycles after its block ends
    starts = np.array([w * 107 for sm in range(2) for slot in range(2) for w in range(3)])
    smid = np.array([sm for sm in range(2) for slot in range(2) for w in range(3)])
    r = LB.analyse(starts, starts + 100, starts, starts + 100, smid, 2, 0.001)
    assert (r["refill_gap_cycles_median"], r["first_wave_spread_cycles_median"], r["blocks_per_sm_min"]) == (7, 0, 6)
    # the span of an SM: 2 x 107 + 100 = 314 cycles (ns here); the event's 1 us leaves 0.686 us of overhead
    assert r["sm_span_cycles_max"] == 314 and r["launch_overhead_us"] == pytest.approx(0.686)
    # simulated, 8 resident blocks per SM on 4 H100 SMs: the gap between one block's last clock read
    # and the next block's first is its stores, exit and the new block's barrier, 46-67 cycles
    s = LB.simulate_one("H100", 8, 2000)
    assert s["resident_simulated"] == 8 and s["blocks_per_sm_min"] == s["blocks_per_sm_max"] == 8 * LB.WAVES
    assert 40 <= s["refill_gap_cycles_median"] <= 70
    # measured on the H100 (2026-12-21): a freed slot gets its next block 437-456 SM cycles later
    # (median) at 8, 24 and 32 resident blocks once a block outlasts the refill (spin >= 20000);
    # the first wave's blocks start about 24 cycles apart (175 / 576 / 777 cycles for 8 / 24 / 32)
    m = json.loads((Path(__file__).resolve().parents[1] / "results" / "h100" / "block_launch_measured.json")
                   .read_text())
    assert m["device"].startswith("NVIDIA H100") and m["n_sm"] == 132
    res = m["results"]
    for R in (8, 24, 32):
        for spin in (20000, 100000):
            assert 430 <= res[f"R{R}_spin{spin}"]["refill_gap_cycles_median"] <= 460
        assert res[f"R{R}_spin20000"]["first_wave_spread_cycles_median"] == {8: 175, 24: 576, 32: 777}[R]
    # what the extra ~390 cycles per refill cost a traversal launch: while-while on Sibenik's primary
    # rays, 12288 blocks over 132 SMs x 25 slots = 3.7 blocks per slot, so 2.7 refills per slot in
    # 129 us x 1980 MHz = 255K cycles: 2.7 x 390 / 255K = 0.4%
    assert 2.7 * (res["R24_spin20000"]["refill_gap_cycles_median"] - 52) / (129.0 * 1980) < 0.005


def test_383_the_kernel_boundary_measured():
    """results/h100/block_boundary_measured_h200.json (`block_launch_bench.py measure-boundary`, the
    device machine's H200): n = 1..32 back-to-back launches of a kernel whose 64-thread blocks exit at
    once, queued behind a spin so that the host's launch latency is hidden. The span grows by 1.48 us
    per launch for one block, 1.81 for one block per SM (132), 2.72 for 1584 and 9.10 for 12288 (a
    traversal launch's grid), all with a 1.36-1.51 us intercept: a kernel boundary costs the GPU about
    1.5 us, and a launch's blocks start and exit at (9.10 - 1.48) us / 12287 blocks = 0.62 ns, 1.23
    SM cycles, a block for the whole card (162 cycles per block and SM). The simulator models neither
    (docs/hardware_correlation.md)."""
    import numpy as np

    m = json.loads((Path(__file__).resolve().parents[1] / "results" / "h100" / "block_boundary_measured_h200.json")
                   .read_text())
    assert m["device"] == "NVIDIA H200" and m["n_sm"] == 132 and m["threads"] == 64
    per_launch = {}
    for grid in (1, 132, 1584, 12288):
        r = m["results"][f"grid{grid}"]
        n = np.array([int(k) for k in r["span_us"]], float)
        slope, intercept = np.polyfit(n, np.array(list(r["span_us"].values())), 1)  # the fit is the file's
        assert slope == pytest.approx(r["us_per_launch"]) and intercept == pytest.approx(r["intercept_us"])
        assert 1.3 <= intercept <= 1.55
        per_launch[grid] = slope
    assert [round(per_launch[g], 2) for g in (1, 132, 1584, 12288)] == [1.48, 1.81, 2.72, 9.10]
    ns_per_block = (per_launch[12288] - per_launch[1]) / 12287 * 1e3
    assert ns_per_block == pytest.approx(0.62, abs=0.005)
    assert ns_per_block * m["clock_khz"] / 1e6 == pytest.approx(1.23, abs=0.01)  # SM cycles per block, whole card
    # the same rate from the 1584-block grid: (2.72 - 1.48) us / 1583 = 0.78 ns: small grids pay more per block
    assert (per_launch[1584] - per_launch[1]) / 1583 * 1e3 == pytest.approx(0.78, abs=0.01)


def test_320_l2_latency_under_load():
    """results/h100/l2_under_load_h200.json (`h100_microbench.py --l2-under-load`, the device machine's
    H200): the chase in block 0 while L other blocks, one per SM, stream 16-B ld.global.cg reads of an
    L2-resident 16 MB buffer. The GPU's L2 latency holds to 16 streaming SMs (281-291 cycles at up to
    2.8 TB/s), then grows: 296.8 at 33 SMs (5.5 TB/s), 344.2 at 66 (9.0 TB/s), 379.8 at 99 and 539.5
    at 131, where the stream saturates at 9.6 TB/s (81 B per bank and clock for 60 banks: the H200
    preset's 76 is the H100's). l2_under_load_simulated.json, the same launch on the H200 preset: the
    unloaded chase 288.7, and one SM streams 1.3x the GPU's (the preset's 1024 MSHRs x 32 B in flight
    against the GPU's about 84-88 B per SM cycle); at the preset's L2 peak (66 SMs, 9.0 TB/s) the
    simulated latency is 498.5 against the GPU's 344.2: the model queues more at saturation (the
    traversal kernels load L2 to about 5%, where neither side queues)."""
    gpu = json.loads((RESULTS / "l2_under_load_h200.json").read_text())
    rows = {r["stream_blocks"]: r for r in gpu["l2_under_load"]}
    assert gpu["table_kb"] == 1024 and gpu["timed_loads"] == 2048 and sorted(rows) == [0, 4, 16, 33, 66, 99, 131]
    lat = {k: r["median_cycles"] for k, r in rows.items()}
    assert all(280 <= lat[k] <= 292 for k in (0, 4, 16))
    assert lat[33] < lat[66] < lat[99] < lat[131] == pytest.approx(539.5, abs=0.05)
    assert rows[131]["stream_gbps"] == pytest.approx(9562, abs=1) and rows[99]["stream_gbps"] > 9600
    sim = json.loads((RESULTS / "l2_under_load_simulated.json").read_text())
    srows = {r["stream_blocks"]: r for r in sim["l2_under_load"]}
    assert sim["preset"] == "H200" and sim["table_kb"] == 64
    assert srows[0]["cycles_per_load"] == pytest.approx(288.7, abs=0.05)
    for k in (4, 16, 33):  # below saturation: the same latency within 4%, 1.3x the GPU's stream per SM
        assert srows[k]["cycles_per_load"] == pytest.approx(lat[k], rel=0.04)
        assert 1.25 <= srows[k]["stream_gbps"] / rows[k]["stream_gbps"] <= 1.33
    assert srows[66]["cycles_per_load"] == pytest.approx(498.5, abs=0.05)
    assert srows[66]["stream_gbps"] == pytest.approx(rows[66]["stream_gbps"], rel=0.01)
    # the docs table is what the two files give
    import sys
    sys.path.insert(0, str(RESULTS.parents[1] / "experiments"))
    import h100_microbench as H
    text = (RESULTS.parents[1] / "docs" / "hardware_correlation.md").read_text()
    block = text.split(H.UNDER_LOAD_BEGIN)[1].split(H.UNDER_LOAD_END)[0]
    assert block.strip() == H.under_load_markdown(gpu, sim).strip()


def test_325_the_occupancy_chase_simulated():
    """l1_latency_bench.py's occupancy chase (chase_sm) on the whole simulated H200: each warp takes its
    slot from its SM's counter (atom.add through shared memory), each lane group its own chain. From the
    L2-resident "miss" table one warp's dependent 16-B loads take the L2 round trip (284) plus the loop's
    shl / imad before and two xor levels after each load (4 cycles each) plus the data stage's vector
    latency (4 + 3 quarter-warps x 2 = 10): 310 and a few cycles of the tag stage and queues (the GPU:
    307.4); from the L1-resident "hit" table, 8 warps of one-line requests take about the L1 hit latency
    (36) plus the same 16 + 10 (and the stage's share; the GPU: 76.4). The "miss" table refuses chain
    counts whose two passes would revisit a line of the SM."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import l1_latency_bench as LB

    miss = LB.simulate_sm_one("H200", "miss", 1, 1, iters=64)
    assert miss["ro_hit_rate"] == 0.0 and 310 <= miss["cycles_per_load_median"] <= 316
    hit = LB.simulate_sm_one("H200", "hit", 1, 8, iters=128)  # 128 warm-up loads cover the 128 lines
    assert hit["warps_on_sm_max"] == 8 and 62 <= hit["cycles_per_load_median"] <= 70
    assert hit["ro_hit_rate"] > 0.45  # the timed pass hits, the warm-up pass fills
    with pytest.raises(ValueError, match="revisit"):
        LB.sm_table_words("miss", 128, 4)  # 512 chains x 2 x 256 loads > 131072 lines
