"""Timing fidelity at full occupancy (issue 12): the measurements of experiments/gpu_timing_correlation.py
on the device machine's H100 (results/h100/timing_measured.json: CUDA events and active-lane
counters; timing_ncu.json: Nsight Compute counters) against the H100 preset's simulation of the same
kernels, BVHs and rays (timing_simulated.json: the depth-first kernels on the whole card, all 132
SMs and every ray, and on 8 SMs with their share of the rays and of L2 and DRAM bandwidth; batch
tracing on 8 SMs). The table of docs/hardware_correlation.md is recomputed here from the committed
JSON; the preset bandwidth checks run the simulator."""
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "h100"
sys.path.insert(0, str(ROOT / "experiments"))

import gpu_timing_correlation as G  # noqa: E402
import preset_bandwidth as PB  # noqa: E402


# the committed comparison (docs/hardware_correlation.md; every kernel on the whole card with the Hopper
# L1 tag stage, the depth-first programs' step in the port's order and the H100 preset's three measured
# costs since 2026-12-23, batch tracing's leaf collection in its port's order since 2026-12-24; the
# depth-first kernels measured again on 2026-12-21 19:35 after the CUDA speculative loop was made to
# reconverge its lanes where the simulator's IPDOM stack does, batch tracing measured on 2026-12-21
# 18:17): 65 of 84 configurations within 15% (60 with batch tracing in the study's step order, 42 with
# the study's step order and without the costs everywhere, 31 before the speculative loop's fix, 21
# before batch tracing ran on the whole card, 0 before the tag stage), the fastest kernel agrees on 3 of
# 6 scene-generations (1 before), 54 / 66 / 59 of 66 within the K, sectors-per-request and limiter
# targets, 58 of 66 within 15% at the GPU's instruction count, 61 of 66 against ncu's kernel duration
# (the CUDA events add the launch overhead: 10.3 us per launch, median)
EXPECTED = {"within_15pct": 62, "same_fastest": 2, "wee_spr_limiter": (58, 66, 56), "pearson": 0.9904,
            "per_instruction_within_15pct": 51, "kernel_time_within_15pct": 61}
# and since 2026-12-24 02:00 the port's triangle test and the L2 hit latency of the footprint chase (284
# cycles, was 378): the simulator got faster nearly everywhere, 65 -> 50 within 15% (the records with 378
# and the study's triangle test are timing_simulated_l2_378.json, test_364); since 2026-12-24 05:45 the
# ports' ray setup and the depth-first ports' triangle-pointer reload: 50 -> 54 within 15%, the same fastest
# kernel 1 -> 0 of 6, limiter verdicts 59 -> 57 (the records before: timing_simulated_port_test.json);
# since 2026-12-24 08:20 the L1 data stage: 54 -> 58 within 15%, 55 -> 61 of 66 against ncu's kernel
# duration, the same fastest kernel 0 -> 2 of 6, limiter 57 -> 58 (the records before:
# timing_simulated_ports.json, test_368); since 2026-12-24 evening the ports' warp vote in the 7 kernels with
# postpone slots: 58 -> 62 within 15%, the same fastest kernel 2 -> 2 of 6 (Conference's primary rays gained,
# its generation 2 lost), limiter 58 -> 56, Pearson 0.9906 -> 0.9904, at the GPU's instruction count 52 -> 51
# (the records before: timing_simulated_pre_vote.json, test_389)


def _load(name):
    return json.loads((RESULTS / name).read_text())


@pytest.fixture(scope="module")
def cmp():
    return G.compare(_load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_simulated.json"),
                     G.COMPARED_SMS)


def test_331_every_measured_configuration_is_validated():
    m = _load("timing_measured.json")
    assert m["device"] == "NVIDIA H100 80GB HBM3" and m["sm_count"] == 132
    # 2 scenes x 3 generations x (10 depth-first kernels + 4 batch variants)
    assert len(m["configs"]) == 2 * 3 * 14 and not m["errors"]
    for k, r in m["configs"].items():
        # the timed run and the counting run: every ray's triangle and t bits equal the reference's
        assert r["validated"] and r["count_run"]["validated"], k
        assert r["rays"] == m["scenes"][k.split("/")[0]][f"rays{k.split('/')[1]}"]


def test_332_occupancy_from_the_compiled_registers():
    """blocks per SM that the driver reports follow from ptxas' register counts (64-thread blocks,
    256-register allocation granules, 64 K registers, at most 32 blocks): the simulated SM is given
    the same number of blocks."""
    m = _load("timing_measured.json")
    text = (RESULTS / "gpu_kernels_ptxas.txt").read_text()
    regs = G.ptxas_registers(text)
    for name, blocks in m["blocks_per_sm"].items():
        assert regs[name] == m["registers"][name]
        per_warp = -(-regs[name] * 32 // 256) * 256
        assert blocks == min(32, 65536 // (2 * per_warp))
    # while_while: 36 registers -> 1280 per warp -> 25 blocks (50 warps); persistent: 31 -> 32 blocks
    assert (m["blocks_per_sm"]["while_while"], m["blocks_per_sm"]["persistent"]) == (25, 32)
    sim = _load("timing_simulated.json")
    for key, r in sim.items():
        kernel = key.split("@")[0].split("/")[2]
        assert r["blocks_per_sm"] == m["blocks_per_sm"][G.BATCH.get(kernel, kernel)], key


def test_333_step_and_test_efficiency_agree(cmp):
    """Per inner-node step and per triangle test, the share of active lanes measured on the H100
    (every ray) and simulated (the whole card, every ray) agree within 0.04 for every kernel, and
    within 0.02 except where GPU atomics order the rays (batch tracing, dynamic fetch on primary rays)."""
    def diff(r):
        return max(abs(r["measured"][k] - r["simulated"][k]) for k in ("step_efficiency", "test_efficiency")
                   if r["measured"][k])
    assert max(diff(r) for r in cmp["rows"]) < 0.04
    ordered_by_atomics = {"batch", "batch_warp", "batch_25", "batch_50", "dynamic_fetch_25", "dynamic_fetch_50"}
    assert max(diff(r) for r in cmp["rows"] if r["kernel"] not in ordered_by_atomics) < 0.02
    # on the whole card (every ray) a kernel whose warps hold fixed groups of rays (persistent warps
    # take 32 consecutive rays at a time) gives the GPU's step and test efficiency to the last digit;
    # dynamic fetch refills single lanes in the order the GPU's atomics happen to give
    # (batch tracing, on the whole card too, compacts its ray lists with atomics: within 0.04 above)
    assert sum(r["sim_n_sm"] == 132 for r in cmp["rows"]) == 84
    whole = [r for r in cmp["rows"] if r["sim_n_sm"] == 132 and r["kernel"] not in G.BATCH]
    assert len(whole) == 60
    assert max(diff(r) for r in whole if r["kernel"] not in ("dynamic_fetch_25", "dynamic_fetch_50",
                                                               "dynamic_fetch_75")) == 0.0
    assert max(diff(r) for r in whole) < 0.008


def test_334_table_and_summary_recomputed(cmp):
    s = cmp["summary"]
    assert s["configs"] == 84 and s["wee_compared"] == s["spr_compared"] == 66  # ncu: 60 depth-first + 6 batch
    table = G.table(cmp)
    assert len(table.splitlines()) == 2 + 84
    # measured Mrays/s of while-while on Sibenik's primary rays: 786432 rays / 0.1411 ms
    assert re.search(r"\| sibenik \| 1 \| while_while \| 5574 \|", table)
    # the targets, as committed (docs/hardware_correlation.md); see the doc for the causes
    assert s["within_15pct"] == EXPECTED["within_15pct"]
    assert sum(v["same_fastest"] for v in s["ranking"].values()) == EXPECTED["same_fastest"]
    assert (s["wee_within_3pts"], s["spr_within_15pct"], s["limiter_agree"]) == EXPECTED["wee_spr_limiter"]
    assert s["pearson_mrays"] == pytest.approx(EXPECTED["pearson"], abs=5e-4)
    assert s["within_15pct_per_instruction"] == EXPECTED["per_instruction_within_15pct"]
    assert (s["within_15pct_kernel_time"], s["kernel_time_compared"]) == (EXPECTED["kernel_time_within_15pct"], 66)
    # CUDA events around one launch include its launch overhead; ncu's gpu__time_duration does not:
    # sibenik/1/while_while 141.1 us by events, 130.4 us by ncu, so 10.7 us of overhead (median over the
    # 66 profiled configurations 10.3 us per launch)
    row = next(r for r in cmp["rows"] if r["config"] == "sibenik/1/while_while")
    assert row["measured"]["event_minus_kernel_us_per_launch"] == pytest.approx(10.72, abs=0.05)
    assert s["median_event_overhead_us_per_launch"] == pytest.approx(10.32, abs=0.01)
    # where the simulator is too fast: every primary-ray (generation 1) configuration (+6.6% to +33%;
    # 11 of 28 within 15%); it is slower on 25 bounce-ray depth-first configurations, Sibenik's
    # generations 2 and 3 (all 20), four of Conference's generation 3 and its generation-2 speculative_3
    # (-15.8% to 0%)
    err = {r["config"]: r["speed_error"] for r in cmp["rows"]}
    primary = {k: e for k, e in err.items() if k.split("/")[1] == "1"}
    assert min(primary.values()) > 0.065 and sum(e <= 0.15 for e in primary.values()) == 11
    # both corrections (the GPU's instruction count, ncu's kernel duration) leave the time per SASS
    # instruction: sibenik/1/while_while (+16.4% by events) +6.9% per instruction over the kernel time.
    # Primary rays then agree within 15% in 19 of 22 profiled (20 before the warp vote) configurations; the memory-bound generations
    # come out slow (the GPU's extra instructions hide behind its L1 stalls, so this measure overstates
    # their work)
    assert row["speed_error"] == pytest.approx(0.1644, abs=5e-4)
    assert row["speed_error_per_instruction_kernel_time"] == pytest.approx(0.0690, abs=5e-4)
    both = s["per_instruction_kernel_time_by_generation"]
    assert [(v["within_15pct"], v["configs"]) for v in both.values()] == [(19, 22), (22, 22), (18, 22)]
    assert both[1]["median"] == pytest.approx(0.0953, abs=5e-4) and both[3]["median"] == pytest.approx(-0.1086, abs=5e-4)
    slower = sorted(k for k, e in err.items() if e <= 0)
    assert len(slower) == 25 and all(k.startswith(("sibenik/2/", "sibenik/3/", "conference/3/")) for k in slower
                                     if k != "conference/2/speculative_3")
    assert sum(k.startswith("sibenik/") for k in slower) == 20 and not any("batch" in k for k in slower)
    assert min(err.values()) == pytest.approx(-0.1581, abs=5e-4)  # sibenik/3/if_if


def test_378_achieved_occupancy_as_ncu_counts_it(cmp):
    """ncu's achieved occupancy is smsp__warps_active / (16 x smsp__cycles_active): resident warps per
    scheduler cycle that has one. The records' `achieved_occupancy` divides by every cycle of every SM
    (the engine's metric), so the drain and idle SMs lower it; over the schedulers' active fraction it
    is ncu's. Sibenik/1/while_while: 0.552 / 0.821 = 0.672 against the GPU's 0.623; Conference/1: 0.244
    / 0.503 = 0.485 against 0.453. By that measure 58 of 66 are within 0.05 (63 before the ports' warp
    vote moved five speculative configurations by +0.002 to +0.006 across the line; 22 over all cycles), the
    simulated higher by 0.033 (median): the GPU's blocks wait about 440 cycles for a freed slot and
    start about 0.6 ns apart (test_383, test_328), the simulator's the cycle after."""
    recs = _load("timing_simulated.json")
    r = recs["sibenik/1/while_while@132"]
    assert G.active_occupancy(r) == pytest.approx(r["achieved_occupancy"] / r["active_fraction"])
    assert (round(r["achieved_occupancy"], 3), round(r["active_fraction"], 3), round(G.active_occupancy(r), 3)) == \
        (0.552, 0.821, 0.672)
    row = next(x for x in cmp["rows"] if x["config"] == "conference/1/while_while")
    assert round(row["simulated"]["achieved_occupancy"], 3) == 0.485 and round(row["measured"]["achieved_occupancy"], 3) == 0.453
    s = cmp["summary"]
    assert (s["occupancy_within_005"], s["occupancy_elapsed_within_005"], s["occupancy_compared"]) == (58, 22, 66)
    assert s["median_occupancy_diff"] == pytest.approx(0.033, abs=5e-4)
    # a record that carries the field takes it as it is
    assert G.active_occupancy({"achieved_occupancy_active": 0.5, "achieved_occupancy": 0.1, "active_fraction": 0.1}) == 0.5
    # and a new record's field is that quotient: 7 blocks of 2 warps on 2 SMs (4 blocks and 3), a loop of
    # tid + 8 trips per lane, so the schedulers idle while others still run
    from simt_sim.builder import KernelBuilder
    from simt_sim.config import H100
    from simt_sim.device import Device

    b = KernelBuilder("occupancy")
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, b.iadd(b.s2r("tid"), 8))):
        b.iadd(i, 1, out=i)
    prog = b.build()
    st = Device(H100.with_(n_sm=2)).launch(prog, 7, 64, {})
    m = G.sim_metrics([st], [prog], [prog], 1)
    assert 0.5 < m["active_fraction"] < 1.0
    assert m["achieved_occupancy_active"] == pytest.approx(m["achieved_occupancy"] / m["active_fraction"], rel=1e-12)


def _adoption(after: str, before: str):
    """adoption_rows of two committed record files, by group; (before, after, configs) within 15% by
    events and (before, after) within 15% of ncu's kernel time."""
    rows = {r["group"]: r for r in G.adoption_rows(_load("timing_measured.json"), _load("timing_ncu.json"),
                                                   _load(after), _load(before))}
    within = {g: (r["before"]["within_15pct"], r["after"]["within_15pct"], r["after"]["configs"]) for g, r in rows.items()}
    kt = {g: (r["before"]["kernel_time_within_15pct"], r["after"]["kernel_time_within_15pct"]) for g, r in rows.items()}
    return rows, within, kt


def test_339_before_and_after_the_ports_schedule():
    """The same comparison with the study's step order on the presets without the measured costs
    (timing_simulated_study_step.json) and with the model as it was before the ports' ray setup
    (timing_simulated_port_test.json: the port's step order everywhere, its triangle test, the measured
    costs and the footprint chase's L2 latency): within 15% by events 42 -> 50 of 84 (primary rays 1 -> 6
    of 28, median +27.4% -> +21.5%), over ncu's kernel time 38 -> 56 of 66."""
    rows, within, kt = _adoption("timing_simulated_port_test.json", "timing_simulated_study_step.json")
    assert within == {"all": (42, 50, 84), "depth-first": (32, 40, 60), "batch tracing": (10, 10, 24),
                      "generation 1": (1, 6, 28), "generation 2": (17, 18, 28), "generation 3": (24, 26, 28)}
    assert kt["all"] == (38, 56) and kt["generation 1"] == (4, 15)
    assert rows["generation 1"]["before"]["median_error"] == pytest.approx(0.274, abs=5e-4)
    assert rows["generation 1"]["after"]["median_error"] == pytest.approx(0.2147, abs=5e-4)


def test_367_the_ports_ray_setup_and_triangle_pointer_reload_adopted():
    """timing_simulated_port_test.json (the model before) against timing_simulated_ports.json (the records
    after, before the L1 data stage): the ports'
    ray setup (three IEEE reciprocals in series, each behind a range check and a branch) everywhere and
    the depth-first ports' triangle-pointer reload. Within 15% by events 50 -> 54 of 84 (generation 2
    18 -> 22), median error +13.5% -> +11.2%; over ncu's kernel time 56 -> 55 of 66 (median +7.7% ->
    +5.3%). Every record is validated and ran the programs it says."""
    rows, within, kt = _adoption("timing_simulated_ports.json", "timing_simulated_port_test.json")
    assert within == {"all": (50, 54, 84), "depth-first": (40, 44, 60), "batch tracing": (10, 10, 24),
                      "generation 1": (6, 6, 28), "generation 2": (18, 22, 28), "generation 3": (26, 26, 28)}
    assert kt["all"] == (56, 55) and kt["generation 1"] == (15, 14)
    assert rows["all"]["before"]["median_error"] == pytest.approx(0.1350, abs=5e-4)
    assert rows["all"]["after"]["median_error"] == pytest.approx(0.1120, abs=5e-4)
    before = _load("timing_simulated_port_test.json")
    assert all(not v.get("port_ray_setup") and not v.get("port_tris_reload") for v in before.values())
    # the same hits, and the programs executed more instructions: the extra ray setup and reloads
    now = _load("timing_simulated_ports.json")
    assert all(now[k]["validated"] and now[k]["warp_insts"] > before[k]["warp_insts"] for k in now)


def test_368_the_l1_data_stage_adopted_and_the_launch_latency_taken_out():
    """timing_simulated_ports.json (before) against timing_simulated_pre_vote.json (the records after it,
    until the ports' warp vote replaced 42 of them: test_389): the L1 data stage on the whole card. By events 54 -> 58 of 84 within 15% (median +11.2% -> +9.9%), over ncu's kernel time 55 -> 61 of
    66 (+5.3% -> +2.5%). Against the speed without the host's launch latency (measure-queued on the H200,
    the time per ray it saved taken from the H100's): 75 -> 79 of 84 within 15%, median +3.9% -> +0.6%;
    batch tracing 24 of 24 both times; primary rays 19 -> 26 of 28; Sibenik's generation 3 now too slow
    in places (28 -> 25 within 15% in generation 3)."""
    m, n, q = _load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_queued_h200.json")
    rows = {r["group"]: r for r in G.adoption_rows(m, n, _load("timing_simulated_pre_vote.json"),
                                                   _load("timing_simulated_ports.json"), G.COMPARED_SMS, q)}
    within = {g: (r["before"]["within_15pct"], r["after"]["within_15pct"]) for g, r in rows.items()}
    assert within == {"all": (54, 58), "depth-first": (44, 45), "batch tracing": (10, 13), "generation 1": (6, 8),
                      "generation 2": (22, 23), "generation 3": (26, 27)}
    queued = {g: (r["before"]["queued_within_15pct"], r["after"]["queued_within_15pct"]) for g, r in rows.items()}
    assert queued == {"all": (75, 79), "depth-first": (51, 55), "batch tracing": (24, 24), "generation 1": (19, 26),
                      "generation 2": (28, 28), "generation 3": (28, 25)}
    assert rows["all"]["after"]["median_error_queued"] == pytest.approx(0.0055, abs=5e-4)
    assert (rows["all"]["before"]["kernel_time_within_15pct"], rows["all"]["after"]["kernel_time_within_15pct"]) == (55, 61)
    # the queued speed: the H100's measured time per ray less what queuing saved on the H200, e.g.
    # sibenik/1/while_while 1 / (1 / 5574.1 - (1 / 5665.3 - 1 / 6035.4)) = 5932 Mrays/s
    row = next(r for r in G.compare(m, n, _load("timing_simulated.json"), G.COMPARED_SMS, q)["rows"]
               if r["config"] == "sibenik/1/while_while")
    assert row["measured"]["mrays_per_s_queued"] == pytest.approx(5932, abs=1)
    assert row["measured"]["queued_gain"] == pytest.approx(6035.4 / 5665.3, abs=1e-4)
    # every configuration queued was validated on the H200, and its isolated speed is the H100's within 11%
    assert q["device"] == "NVIDIA H200" and len(q["configs"]) == 84 and not q["errors"]
    assert all(v["validated"] for v in q["configs"].values())
    assert all(0.89 <= q["configs"][k]["isolated"]["mrays_per_s"] / v["mrays_per_s"] <= 1.08
               for k, v in m["configs"].items())
    # the L1 stage's busy share against ncu's L1TEX throughput, primary rays: 0.15 -> 0.28 (GPU 0.27, median)
    now, before = _load("timing_simulated_pre_vote.json"), _load("timing_simulated_ports.json")
    prim = [k for k in n if not k.startswith("_") and k.split("/")[1] == "1"]
    gpu = float(np.median([n[k]["l1tex__throughput.avg.pct_of_peak_sustained_elapsed"] / 100 for k in prim]))
    assert gpu == pytest.approx(0.267, abs=0.005)
    assert float(np.median([before[k + "@132"]["l1_tag_busy"] for k in prim])) == pytest.approx(0.152, abs=0.005)
    assert float(np.median([now[k + "@132"]["l1_tag_busy"] for k in prim])) == pytest.approx(0.282, abs=0.005)


def test_336_docs_block_is_up_to_date():
    """docs/hardware_correlation.md's generated block equals what the committed JSON gives
    (`python experiments/gpu_timing_correlation.py docs` rewrites it)."""
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    expected = G.report_markdown(_load("timing_measured.json"), _load("timing_ncu.json"),
                                 _load("timing_simulated.json"), before=_load("timing_simulated_study_step.json"),
                                 previous=_load("timing_simulated_port_test.json"),
                                 queued=_load("timing_queued_h100.json"), ports=_load("timing_simulated_ports.json"),
                                 warp_states=_load("timing_simulated_warp_states.json"),
                                 ports_queued=_load("timing_queued_h200.json"),
                                 pre_vote=_load("timing_simulated_pre_vote.json"))
    assert G.doc_block(text, G.DOC_BEGIN, G.DOC_END).strip() == expected.strip()
    rows = G.queued_card_rows(_load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_simulated.json"),
                              {"h100": _load("timing_queued_h100.json"), "h200": _load("timing_queued_h200.json")})
    assert G.doc_block(text, G.QUEUED_DOC_BEGIN, G.QUEUED_DOC_END).strip() == G.queued_card_markdown(rows).strip()


def test_337_what_each_simulated_record_ran():
    """Every configuration on the whole card (132 SMs, every ray of the measured launch), on the H100
    preset with the three measured costs (LDC 34, taken branch 14, divergent branch 20), the slab test
    in two-operand min/max as nvcc compiles it for sm_90, and the depth-first programs' inner step in
    the port's order (depth_first's port_schedule, and batch tracing's leaf collection in its cubin's:
    batch.PORT_LOAD_SCHEDULE; the CUDA port has had the same leaf collection since its re-measurement);
    the ray-triangle test as the port's SASS runs it (port_triangle_test), the ports' ray setup
    (port_ray_setup) and, in the depth-first kernels, their triangle-pointer reload (port_tris_reload),
    the footprint chase's L2 hit latency (284), the L1 data stage (2026-12-24) and, in the speculative and
    dynamic-fetch kernels, the ports' warp vote (port_warp_vote, 2026-12-24 evening)."""
    m = _load("timing_measured.json")
    sim = _load("timing_simulated.json")
    assert G.BATCH_PORT_CURRENT and G.PORT_SCHEDULE and m["batch_measurement"]["measured_at"] == "2026-12-21 18:17:11"
    assert len(sim) == 84 and all(k.endswith("@132") for k in sim)
    for s_, g, k in G.configs():
        base = G.key(s_, g, k)
        r = sim[f"{base}@132"]
        assert r["n_sm"] == 132 and r["rays"] == m["configs"][base]["rays"] == m["scenes"][s_][f"rays{g}"], base
        assert r["validated"] and r["two_operand_minmax"] is True and r["port_schedule"] is True, base
        assert r["port_triangle_test"] is G.PORT_TRIANGLE_TEST is True, base
        # the ports' ray setup everywhere, their triangle-pointer reload in the depth-first kernels
        assert r["port_ray_setup"] is G.PORT_RAY_SETUP is True, base
        assert r.get("port_tris_reload") is (None if k in G.BATCH else True) and G.PORT_TRIS_RELOAD, base
        # and, in the 7 kernels with postpone slots, the step's vote as the ports' __any_sync runs it
        # (ballot, warpsync with the H100 preset's 7 cycles, vote; 2026-12-24 evening)
        assert r.get("port_warp_vote") is (True if k in G.SPECULATIVE else None) and G.PORT_WARP_VOTE, base
        assert (r["config"]["l2_hit_latency"], r["config"]["dram_latency"]) == (284, 500), base
        assert {c: r["config"][c] for c in ("const_latency", "taken_branch_latency", "divergent_branch_latency")} \
            == {"const_latency": 34, "taken_branch_latency": 14, "divergent_branch_latency": 20}, base
        # simulated with the Hopper L1 tag stage (one 128-B line per SM cycle) and its data stage (a word
        # per lane per cycle; vector loads 4 + 2 per further lane group later): the stage's busy share
        assert r["l1_tag_busy"] > 0, base
        assert {c: r["config"][c] for c in ("l1_load_cycles_per_word", "l1_vector_load_latency",
                                            "l1_load_group_latency")} == {
            "l1_load_cycles_per_word": 1.0, "l1_vector_load_latency": 4.0, "l1_load_group_latency": 2.0}, base
        if k in G.BATCH:  # the whole card runs the host loop's passes the GPU runs
            assert r["passes"] == m["configs"][base]["passes"], base


def test_363_batch_tracing_per_phase_against_ncus_kernel_durations():
    """Plain batch tracing, phase by phase, against ncu's gpu__time_duration of every launch of its host
    loop (results/h100/ncu/batch_*.csv): sibenik/1 runs 4 passes (4 collections, 4 compactions, 4
    intersections: 225.5 / 73.5 / 87.3 us on the GPU). With the port's step order and the L2 latency of
    378 (timing_simulated_l2_378.json) the collection was within -8% to +10% everywhere, compaction 9-23%
    slow, intersection 18-34% fast; with the footprint chase's 284 and the port's triangle test
    (timing_simulated_port_test.json) the collection was 0% to +22% fast, compaction 8-22% slow,
    intersection 25-52% fast; with the ports' ray setup too (its three serialized reciprocals in the
    collection and the intersection kernels; timing_simulated_ports.json) the collection was 0% to +21%
    fast, compaction 8-22% slow, intersection 18-50% fast; with the L1 data stage the collection is -2% to
    +18%, compaction 8-22% slow, intersection 21-43% fast."""
    rows = {r["config"]: r for r in G.batch_phase_rows(RESULTS / "ncu", _load("timing_simulated.json"))}
    assert len(rows) == 6
    sib = rows["sibenik/1/batch"]
    assert sib["launches"] == {"collect": 4, "compact": 4, "intersect": 4}
    assert sib["gpu_us"] == pytest.approx({"collect": 225.536, "compact": 73.536, "intersect": 87.296}, abs=1e-3)
    # the simulated cycles of each phase over the preset's 1980 MHz
    rec = _load("timing_simulated.json")["sibenik/1/batch@132"]
    assert sib["sim_us"]["collect"] == pytest.approx(rec["cycles_by_phase"]["collect"] / 1980.0)

    def errors(name):
        rs = G.batch_phase_rows(RESULTS / "ncu", _load(name))
        return {ph: (min(r["speed_error"][ph] for r in rs), max(r["speed_error"][ph] for r in rs)) for ph in G.PHASES}
    before, now = errors("timing_simulated_l2_378.json"), errors("timing_simulated_port_test.json")
    assert -0.085 <= before["collect"][0] and before["collect"][1] <= 0.105
    assert -0.235 <= before["compact"][0] and before["compact"][1] <= -0.085
    assert 0.175 <= before["intersect"][0] and before["intersect"][1] <= 0.345
    assert -0.005 <= now["collect"][0] and now["collect"][1] <= 0.225
    assert -0.225 <= now["compact"][0] and now["compact"][1] <= -0.07
    assert 0.245 <= now["intersect"][0] and now["intersect"][1] <= 0.52
    ports = errors("timing_simulated_ports.json")
    assert 0.0 <= ports["collect"][0] and ports["collect"][1] <= 0.21
    assert -0.225 <= ports["compact"][0] and ports["compact"][1] <= -0.075
    assert 0.18 <= ports["intersect"][0] and ports["intersect"][1] <= 0.50
    current = errors("timing_simulated.json")
    assert -0.02 <= current["collect"][0] and current["collect"][1] <= 0.18
    assert -0.225 <= current["compact"][0] and current["compact"][1] <= -0.075
    assert 0.21 <= current["intersect"][0] and current["intersect"][1] <= 0.434


def test_364_the_l2_latency_of_the_footprint_chase_against_the_old_378():
    """timing_simulated_l2_378.json: the 84 whole-card records with the H100 preset's L2 latency of 378 (a
    chase whose timed loads had DRAM loads in them) and the study's triangle test, batch tracing's
    collection already in the port's order: 65 of 84 within 15%, the fastest kernel on 3 of 6
    scene-generations, Pearson 0.9926. With the footprint chase's 284 and the port's triangle test (the
    lone warps' traversal step then agrees within 3% on all three, Sibenik generation 3 included:
    test_360) the simulator is faster almost everywhere: 50 of 84, 1 of 6, K within 3 points 54 -> 58.
    Where the 94 cycles went on the GPU at full occupancy is open: the GPU's L2 latency holds at the
    traversal kernels' L2 load (test_320)."""
    m, n = _load("timing_measured.json"), _load("timing_ncu.json")
    old = G.compare(m, n, _load("timing_simulated_l2_378.json"), G.COMPARED_SMS)["summary"]
    now = G.compare(m, n, _load("timing_simulated_port_test.json"), G.COMPARED_SMS)["summary"]
    assert (old["within_15pct"], now["within_15pct"]) == (65, 50)
    assert (sum(v["same_fastest"] for v in old["ranking"].values()),
            sum(v["same_fastest"] for v in now["ranking"].values())) == (3, 1)
    assert (old["wee_within_3pts"], now["wee_within_3pts"]) == (54, 58)
    assert old["pearson_mrays"] == pytest.approx(0.9926, abs=5e-4)
    assert all(not v.get("port_triangle_test") and "l2_hit_latency" not in v["config"]
               for v in _load("timing_simulated_l2_378.json").values())


def test_338_the_whole_card_against_its_8_sm_share():
    """The study's step order on the presets before the measured costs (timing_simulated_study_step.json),
    simulated both on the whole card and on 8 SMs with their share of the rays and bandwidth: the 8-SM
    share (the rays of the 64-ray blocks b with b mod 132 < 8) is never slower where each ray sits in a
    fixed block, since the whole card has a longer tail (measured: 2.6% slower or more); persistent
    kernels take rays from a global counter in a different order across 132 SMs than across 8 (-24% to
    -6%). (The adopted model ran the whole card only.)"""
    m = _load("timing_measured.json")
    sim = _load("timing_simulated_study_step.json")
    for s_, g, k in G.configs():
        base = G.key(s_, g, k)
        share, whole = sim[f"{base}@8"], sim[f"{base}@132"]
        assert share["rays"] == len(G.ray_subset(m["configs"][base]["rays"], 8, 132)), base
        assert whole["two_operand_minmax"] and share["two_operand_minmax"] and whole["validated"], base
        if k in G.BATCH:
            # the 8-SM share, whose rays lack the few with the most leaves, runs as many passes or fewer
            assert whole["passes"] == m["configs"][base]["passes"] >= share["passes"], base
            continue
        gain = whole["mrays_per_s"] / share["mrays_per_s"] - 1
        assert gain <= (0.05 if k in G.PERSISTENT else 0.0), base


def test_335_every_preset_streams_and_caches_at_published_or_measured_rates():
    res = PB.audit()
    for name, r in res.items():
        # an L2 that cannot outrun DRAM makes memory-bound kernels look L2-bound (the H100 defect)
        assert r["peak_l2_gbps"] > r["peak_dram_gbps"], name
    h100 = res["H100"]
    measured = _load("timing_measured.json")["microbench"]
    # the H100's L2-resident read: measured 7186 GB/s (32 MB, ld.global.cg); DRAM stream measured 3031
    # (7221 simulated, 0.5% above, with the L2 hit latency of the footprint chase, 284 cycles; with the
    # earlier 378 it was 7150, 2.3% below)
    assert h100["l2_resident"]["gbps"] == pytest.approx(measured["l2_read_gbps_32mb"], rel=0.03)
    assert h100["dram_stream"]["gbps"] == pytest.approx(measured["dram_read_gbps"], rel=0.10)
    # GTX680: 64 MSHRs per SMX held a stream to 34% of peak; now the DRAM limits it
    assert res["GTX680"]["dram_stream"]["gbps"] >= 0.9 * res["GTX680"]["peak_dram_gbps"]


def test_369_simulate_overrides_are_parsed_checked_and_never_mixed(tmp_path):
    assert G.parse_sets(["l1_data_stage_pipelined=true", "l2_hit_latency=300"]) == \
        {"l1_data_stage_pipelined": True, "l2_hit_latency": 300}
    for bad in ("l1_data_stage_pipelined", "=1", "x=not-json"):
        with pytest.raises(SystemExit, match="--set"):
            G.parse_sets([bad])
    # a file whose records ran with other overrides is refused before anything is simulated
    out = tmp_path / "sim.json"
    out.write_text(json.dumps({"sibenik/1/while_while@132": {"mrays_per_s": 1.0}}))
    with pytest.raises(SystemExit, match="overrides"):
        G.simulate(str(RESULTS / "timing_measured.json"), str(out), 132, 1,
                   overrides={"l1_data_stage_pipelined": True})


def test_387_the_launch_latency_measured_on_the_h100():
    """measure-queued on the device machine's H100 (timing_queued_h100.json, 2026-12-24 17:47): all 84
    configurations validated, isolated and queued; the 10-us spin 20.3 us isolated, 13.0 us queued. Its
    isolated speeds are 0.977 of timing_measured.json's (median, 0.89-1.01: a repeated measurement three days
    later); queuing gained 1.062 (median, 1.012-1.348; the H200 1.034). The simulated speed against the
    speed without the launch latency (since the ports' warp vote, test_389): 79 of 84 within 15% (median
    -2.3%) with the H100's saved time per ray taken from timing_measured.json, 77 of 84 (+1.5%) against its
    own queued speeds; the H200's gave 80 (+0.3%) and 81 (-0.7%). The same fastest kernel: 1 of 6 with the
    H100's."""
    m, n, sim = _load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_simulated.json")
    q, q2 = _load("timing_queued_h100.json"), _load("timing_queued_h200.json")
    assert q["device"] == "NVIDIA H100 80GB HBM3" and q["clock_mhz"] == 1980.0 and len(q["configs"]) == 84
    assert not q["errors"] and all(v["validated"] for v in q["configs"].values())
    assert q["spin_10us_ms"]["isolated"] == pytest.approx(0.0203, abs=1e-4)
    assert q["spin_10us_ms"]["queued"] == pytest.approx(0.0130, abs=1e-4)
    iso = [q["configs"][k]["isolated"]["mrays_per_s"] / v["mrays_per_s"] for k, v in m["configs"].items()]
    assert float(np.median(iso)) == pytest.approx(0.977, abs=0.001) and 0.89 <= min(iso) and max(iso) <= 1.01
    s = G.compare(m, n, sim, G.COMPARED_SMS, q)["summary"]
    # (80 of 84, -2.0%, before the ports' warp vote: test_389)
    assert (s["within_15pct_queued"], round(s["median_speed_error_queued"], 3)) == (79, -0.023)
    assert s["queued_gain_median"] == pytest.approx(1.062, abs=5e-4) and s["same_fastest_queued"] == 1
    # the saved time per ray: sibenik/1/while_while 1 / (1 / 5574.1 - (1 / 5608.4 - 1 / 5995.6)) Mrays/s
    row = next(r for r in G.compare(m, n, sim, G.COMPARED_SMS, q)["rows"] if r["config"] == "sibenik/1/while_while")
    c = q["configs"]["sibenik/1/while_while"]
    expect = 1 / (1 / m["configs"]["sibenik/1/while_while"]["mrays_per_s"]
                  - (1 / c["isolated"]["mrays_per_s"] - 1 / c["queued"]["mrays_per_s"]))
    assert row["measured"]["mrays_per_s_queued"] == pytest.approx(expect, rel=1e-9)
    assert expect == pytest.approx(5956, abs=1)
    rows = {(r["card"], r["group"]): r for r in G.queued_card_rows(m, n, sim, {"h100": q, "h200": q2})}
    got = {k: (r["within_15pct_transfer"], round(r["median_error_transfer"], 3), r["within_15pct_direct"],
               round(r["median_error_direct"], 3)) for k, r in rows.items() if k[1] == "all"}
    assert got == {("h100", "all"): (79, -0.023, 77, 0.015), ("h200", "all"): (80, 0.003, 81, -0.007)}
    # the kernel boundary on the H100: 1.90 / 2.01 / 2.85 / 9.30 us per back-to-back launch
    b = _load("block_boundary_measured_h100.json")
    assert b["device"] == "NVIDIA H100 80GB HBM3"
    assert [round(b["results"][f"grid{g}"]["us_per_launch"], 2) for g in (1, 132, 1584, 12288)] == [1.90, 2.01, 2.85, 9.30]


def test_388_how_far_the_card_ranks_its_own_kernels():
    """The H100's three measurements (events 2026-12-21; measure-queued's isolated and queued launches,
    2026-12-24) against each other and the simulator. Fastest per measurement, e.g. sibenik/2:
    speculative_1 by events, dynamic_fetch_warp isolated and queued; they agree only on the primary rays
    (while_while, both scenes): 2 of 6, and the simulator names it on both since the ports' warp vote
    (Conference: while_while 4267 against speculative_1's 4237 simulated Mrays/s; before it speculative_1's
    4359 was 2.1% ahead, where the card's queued 3845 / 3952 put it 2.7% behind: test_389). The band: 90% of
    |isolated / events speed over the scene-generation's median ratio - 1| is within 3.0% (median 1.0%);
    3845 / 3952 = 0.973 >= 1 - 0.030, so speculative_1 is within it there, and every scene-generation's
    simulated fastest lies in the band."""
    m, sim, q = _load("timing_measured.json"), _load("timing_simulated.json"), _load("timing_queued_h100.json")
    rr = G.ranking_reproducibility(m, sim, q)
    assert (round(rr["band"], 3), round(rr["median_rank_noise"], 3)) == (0.030, 0.010)
    assert rr["gpu_pairs_same_fastest"] == {"events/isolated": 2, "events/queued": 4, "isolated/queued": 4}
    assert (rr["decidable"], rr["same_fastest_where_decidable"], rr["simulated_in_band"]) == (2, 2, 6)
    sg = rr["scene_generations"]
    assert {k for k, v in sg.items() if v["agree"]} == {"sibenik/1", "conference/1"}
    assert sg["sibenik/2"]["fastest"] == {"events": "speculative_1", "isolated": "dynamic_fetch_warp",
                                          "queued": "dynamic_fetch_warp"}
    c1 = sg["conference/1"]
    assert c1["fastest"]["queued"] == c1["fastest_simulated"] == "while_while"
    assert c1["tied"] == ["while_while", "speculative_1"] and c1["simulated_gap"] == 0.0
    w, s1 = (q["configs"][f"conference/1/{k}"]["queued"]["mrays_per_s"] for k in ("while_while", "speculative_1"))
    assert (round(w), round(s1)) == (3952, 3845)
    before = G.ranking_reproducibility(m, _load("timing_simulated_pre_vote.json"), q)["scene_generations"]
    assert before["conference/1"]["fastest_simulated"] == "speculative_1"
    assert before["conference/1"]["simulated_gap"] == pytest.approx(1 - 4267 / 4359, abs=5e-4)
    # the card agrees with itself better than the simulator agrees with it (Spearman 0.93-0.98 against
    # 0.78-0.93 per scene-generation)
    assert min(v["spearman_gpu"] for v in sg.values()) == pytest.approx(0.934, abs=0.001)
    assert max(v["spearman_sim"] for v in sg.values()) == pytest.approx(0.925, abs=0.001)
    assert min(v["spearman_sim"] for v in sg.values()) == pytest.approx(0.776, abs=0.001)
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert G.doc_block(text, G.RANK_DOC_BEGIN, G.RANK_DOC_END).strip() == G.ranking_markdown(rr).strip()
    with pytest.raises(ValueError, match="one card with itself"):
        G.ranking_reproducibility(m, sim, _load("timing_queued_h200.json"))


def test_389_the_ports_warp_vote_adopted():
    """The 42 configurations of the 7 kernels with postpone slots simulated again with the ports' warp vote
    (build_kernel's port_warp_vote: ballot, warpsync of 7 cycles, vote per step); the other 42 records are
    the same ones as before (timing_simulated_pre_vote.json). Within 15% by events 58 -> 62 of 84, without
    the launch latency 80 -> 79; the GPU executes 1.024x -> 1.006x these kernels' simulated warp
    instructions (median over their 42 profiled configurations); Conference's primary rays name the card's
    fastest kernel (while-while 4267 against speculative_1 4359 -> 4237 simulated Mrays/s)."""
    m, n, q = _load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_queued_h100.json")
    from traversal_programs import depth_first as DF

    assert G.SPECULATIVE == {k for k, v in DF.KERNELS.items() if v.postpone > 0}  # the kernels with the vote
    now, pre = _load("timing_simulated.json"), _load("timing_simulated_pre_vote.json")
    assert set(now) == set(pre) and len(now) == 84
    changed = {k for k in now if now[k] != pre[k]}
    assert changed == {k for k in now if k.split("/")[2].split("@")[0] in G.SPECULATIVE} and len(changed) == 42
    assert all(now[k]["validated"] and now[k]["port_warp_vote"] and not pre[k].get("port_warp_vote") for k in changed)
    # 2 instructions more per step: every changed configuration executes more warp instructions
    assert all(now[k]["warp_insts"] > pre[k]["warp_insts"] for k in changed)
    rows = {r["group"]: r for r in G.adoption_rows(m, n, now, pre, G.COMPARED_SMS, q)}
    assert (rows["all"]["before"]["within_15pct"], rows["all"]["after"]["within_15pct"]) == (58, 62)
    assert (rows["all"]["before"]["queued_within_15pct"], rows["all"]["after"]["queued_within_15pct"]) == (80, 79)
    ratio = [float(np.median([r["measured"]["warp_insts"] / r["simulated"]["warp_insts"]
                              for r in G.compare(m, n, sim, G.COMPARED_SMS)["rows"]
                              if r["kernel"] in G.SPECULATIVE and "warp_insts" in r["measured"]])) for sim in (pre, now)]
    assert [round(x, 3) for x in ratio] == [1.024, 1.006]
    sp = {k: round(now[f"conference/1/{k}@132"]["mrays_per_s"]) for k in ("while_while", "speculative_1")}
    assert sp == {"while_while": 4267, "speculative_1": 4237}
    assert round(pre["conference/1/speculative_1@132"]["mrays_per_s"]) == 4359
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert G.doc_block(text, G.VOTE_DOC_BEGIN, G.VOTE_DOC_END).strip() == G.warp_vote_markdown(m, n, now, pre, q).strip()
