"""Per-SASS-instruction counts of the depth-first kernels on the device's H100 (issue 12):
results/h100/sass_profile.json, made by experiments/gpu_sass_profile.py from Nsight Compute's
SourceCounters. Checks that the timed CUDA kernels group their lanes as the counting kernels (and
the simulator) do, what the speculative loop did before its lanes were reconverged, and where the
GPU's remaining extra instructions are."""
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "h100"
sys.path.insert(0, str(ROOT / "experiments"))

import gpu_sass_profile as SP  # noqa: E402


def _load(name):
    return json.loads((RESULTS / name).read_text())


@pytest.fixture(scope="module")
def prof():
    return _load("sass_profile.json")


def test_341_timed_kernels_group_lanes_as_the_counting_kernels(prof):
    """The slab test's min/max runs once per inner-node step and the test's reciprocal once per
    ray-triangle test, so their executed counts are the timed kernel's steps and tests. Every kernel
    whose warps hold fixed rays (and dynamic_fetch_warp, which refills only whole warps) executes
    exactly the counting kernel's steps and tests with exactly its active lanes; dynamic fetch
    25 / 50 / 75 within 3% (the order in which atomics hand out rays differs between launches)."""
    run = prof["run"]
    assert run["measured_at"] == _load("timing_measured.json")["measured_at"]
    assert len(run["source"]) == 40  # 4 scene-generations x 10 kernels
    for k, v in run["source"].items():
        c = run["count_runs"][k]
        if k.split("/")[2] in ("dynamic_fetch_25", "dynamic_fetch_50", "dynamic_fetch_75"):
            assert abs(v["steps"] / c["steps"] - 1) < 0.03 and abs(v["tests"] / c["tests"] - 1) < 0.03, k
            assert abs(v["step_efficiency"] - c["step_efficiency"]) < 0.01, k
        else:
            assert (v["steps"], v["tests"]) == (c["steps"], c["tests"]), k
            assert v["step_efficiency"] == pytest.approx(c["step_efficiency"], abs=1e-12), k
            assert v["test_efficiency"] == pytest.approx(c["test_efficiency"], abs=1e-12), k


def test_342_before_the_fix_the_speculative_loop_ran_leaf_rounds_apart(prof):
    """Before gpu_kernels.cu's speculative loop reconverged its lanes with __syncwarp, the timed
    speculative kernels (and dynamic_fetch_warp) executed 2.09-4.85x the counted tests at 0.04-0.29
    average lane occupancy: lanes that left the inner loop first ran their leaf rounds alone. The
    non-speculative kernels were unaffected (1.00x)."""
    before, counts = prof["before"]["source"], prof["run"]["count_runs"]
    ratios = {}
    for k, v in before.items():
        ratios[k] = v["tests"] / counts[k]["tests"]
        if k.split("/")[2] in SP.DF_KERNELS[:2] + ("persistent",):
            assert ratios[k] == 1.0, k
    spec = [r for k, r in ratios.items() if k.split("/")[2].startswith("speculative") or k.endswith("fetch_warp")]
    assert len(spec) == 16 and 2.08 < min(spec) and max(spec) < 4.86


def test_343_source_counters_sum_to_ncus_instruction_count(prof):
    """The per-instruction counts of the source-counter pass add up to the instruction counter of the
    ncu pass that timing_ncu.json holds (a separate launch of the same binary): within 0.03% for kernels
    whose warps hold fixed rays (the source counters miss 41 to 40,794 of 53-275 M warp instructions;
    while-while and persistent, one program, miss the same number), within 0.5% for the dynamic-fetch
    kernels, whose atomics hand out rays in another order in every launch."""
    ncu = _load("timing_ncu.json")
    for k, v in prof["run"]["source"].items():
        assert sum(v["classes"].values()) == v["warp_insts"]
        n = ncu[k]["smsp__inst_executed.sum"]
        fixed = k.split("/")[2] in ("while_while", "if_if", "speculative_1", "speculative_2", "speculative_3")
        assert abs(v["warp_insts"] / n - 1) < (3e-4 if fixed else 5e-3), k
    s1, sp = (prof["run"]["source"][f"sibenik/2/{k}"]["warp_insts"] - ncu[f"sibenik/2/{k}"]["smsp__inst_executed.sum"]
              for k in ("while_while", "persistent"))
    assert s1 == sp == -23258


def test_344_where_the_gpus_extra_instructions_are(prof):
    """GPU (nvcc's SASS) against the simulated program over the same rays, by instruction class.
    Both execute the slab test's 24 min/max per step exactly as often; the GPU's extra instructions
    are its reconvergence instructions (BSSY / BSYNC / WARPSYNC / BREAK: the simulator's IPDOM stack
    needs a few ssy / brk), address and move arithmetic (IMAD, IMAD.WIDE for 64-bit addresses, VIADD,
    LEA) and kernel-parameter reloads (LDC) inside the loops; the simulator's programs spend more on
    predicates (its ISA combines predicates with pand / por / pnot, where FSETP / ISETP combine them in
    the compare)."""
    sim, run = prof["simulated"], prof["run"]["source"]
    assert len(sim) >= 12
    simulated = _load("timing_simulated_study_step.json")
    for k, s in sim.items():
        g = run[k]
        assert g["classes"]["slab_minmax"] == s["classes"]["slab_minmax"], k
        # the functional run executes the timing run's instruction stream (whole card, every ray)
        assert s["warp_insts"] == simulated[f"{k}@132"]["warp_insts"], k
        extra = {c: g["classes"].get(c, 0) - s["classes"].get(c, 0) for c in list(SP.SASS_CLASSES) + ["other"]}
        assert extra["reconvergence"] > 0 and extra["constant_load"] > 0 and extra["int_address_move"] > 0, k
        assert extra["predicate"] < 0, k


import occupancy_sweep as OS  # noqa: E402
from traversal_programs import depth_first as DF  # noqa: E402


@pytest.fixture(scope="module")
def occ():
    return _load("occupancy_measured.json"), _load("occupancy_simulated_study_step.json")


def test_345_the_primary_ray_error_is_largest_at_low_occupancy(occ):
    """experiments/occupancy_sweep.py: the persistent kernel with exactly k resident blocks per SM
    (k = 1..32) on the H100 and on the simulated whole card. The simulator is too fast by +28% to
    +48% at 1-8 blocks per SM on every swept scene-generation, and the error shrinks towards full
    occupancy (Sibenik's primary rays +28% at 32, Conference's +19%, Sibenik generation 3 -4%): a
    latency error, which more warps hide, not a throughput one."""
    meas, sim = occ
    assert meas["device"] == "NVIDIA H100 80GB HBM3" and meas["registers"] == 31
    assert all(v["validated"] for v in meas["configs"].values()) and all(v["validated"] for v in sim.values()
                                                                          if "blocks_per_sm" in v)
    rows = OS.compare(meas, sim)
    assert len(rows) == 18
    err = {(r["config"], r["blocks_per_sm"]): r["error"] for r in rows}
    for c in ("sibenik/1/persistent", "sibenik/3/persistent", "conference/1/persistent"):
        low = [err[(c, k)] for k in (1, 2, 4)]
        assert min(low) > 0.25, c
        assert err[(c, 32)] < min(low) - 0.1, c
    assert err[("sibenik/1/persistent", 32)] == pytest.approx(0.280, abs=5e-3)
    assert err[("sibenik/3/persistent", 32)] == pytest.approx(-0.043, abs=5e-3)
    # on the GPU, Sibenik's primary rays run faster with 16 blocks per SM than with 32 (5117 against
    # 4865 Mrays/s); the simulator agrees in direction (6958 against 6227)
    g = meas["configs"]
    assert g["sibenik/1/persistent@16"]["mrays_per_s"] > g["sibenik/1/persistent@32"]["mrays_per_s"]
    assert sim["sibenik/1/persistent@16"]["mrays_per_s"] > sim["sibenik/1/persistent@32"]["mrays_per_s"]
    # 32 blocks per SM is the committed full-occupancy simulation of the persistent kernel
    full = _load("timing_simulated_study_step.json")
    for c in ("sibenik/1/persistent", "sibenik/3/persistent", "conference/1/persistent"):
        assert sim[f"{c}@32"]["mrays_per_s"] == pytest.approx(full[f"{c}@132"]["mrays_per_s"], rel=1e-12)


def test_346_one_warp_is_slower_on_the_gpu_though_the_chained_latencies_agree(occ):
    """One warp (and one block of two) of the persistent kernel over 2048 rays: the H200 (the GH100 SM)
    takes 1.55-1.59x the simulated time on primary rays and 1.33-1.34x on Sibenik generation 3. The
    dependent-issue latencies of the slab test's FFMA / FMNMX and of IMAD measure 4.1-4.5 SM cycles
    per operation with the loop's overhead (the preset: 4), a local-memory chase 41.3 and a read-only
    broadcast chase 39.3 (the preset: L1 hit 36 plus the address's 4): the gap is not in those latencies."""
    meas, sim = occ
    from simt_sim.config import preset

    cfg = preset("H100")
    r = OS.single_ratios(meas, sim)
    assert len(r) == 6 and meas["single_device"] == "NVIDIA H200"
    assert all(1.54 < v < 1.60 for c, v in r.items() if "/1/" in c)
    assert all(1.32 < v < 1.35 for c, v in r.items() if "/3/" in c)
    lat = meas["latency"]
    for name in ("lat_ffma", "lat_fmin", "lat_fmin_fmax", "lat_imad"):
        assert cfg.alu_latency <= lat[name] < cfg.alu_latency + 0.6, name
    assert lat["lat_ldl"] == pytest.approx(cfg.l1_hit_latency + cfg.alu_latency, rel=0.05)
    # the node fetches' path: read-only broadcast loads (LDG.E.CONSTANT, a warm 32 KB table) 39.3 cycles,
    # against the preset's read-only path through L1 (36) plus the address's IMAD.WIDE (4)
    assert cfg.ro_via_l1
    for name in ("lat_ldg128", "lat_ldg32"):
        assert lat[name] == pytest.approx(cfg.l1_hit_latency + cfg.alu_latency, rel=0.05), name


def test_347_a_loop_iteration_and_a_divergent_exit_cost_the_gpu_more(occ):
    """lat_loop_rolled, one warp: per inner iteration VIADD, FFMA, ISETP and a taken back-edge BRA (the
    simulated twin: iadd, ffma, isetp and its loop's branches), trip counts 1-8 or 9-16 from an LCG,
    the same in every lane or per lane. Eight more trips per outer iteration cost the H200 224 cycles,
    28 per inner iteration, against 144 (18) simulated. The rest of an outer iteration costs the GPU 69
    cycles with every lane on the same trip count and 158 when the trip counts differ (the divergent
    exit and reconvergence: +89), against 35 and 35 simulated."""
    meas, sim = occ
    g, s = meas["loop"], sim["loop"]
    cyc = (lambda d, k: d[k]["cycles_per_outer_iteration"])
    gpu_iter = (cyc(g, "lat_loop_rolled_uniform_base8") - cyc(g, "lat_loop_rolled_uniform")) / 8
    sim_iter = (cyc(s, "uniform_base8") - cyc(s, "uniform")) / 8
    assert gpu_iter == pytest.approx(28.0, abs=0.01) and sim_iter == pytest.approx(18.0, abs=0.01)
    assert (cyc(g, "lat_loop_rolled_divergent_base8") - cyc(g, "lat_loop_rolled_divergent")) / 8 == pytest.approx(28.0, abs=0.01)
    # mean trips per outer iteration over the timed iterations 256-511: same in every lane / the warp's maximum
    uni = OS.lcg_trip_counts(512, True)[256:, 0].mean()
    div = OS.lcg_trip_counts(512, False)[256:].max(axis=1).mean()
    assert (uni, div) == (1162 / 256, 2032 / 256)  # 4.54, 7.94
    rest = {k: cyc(g, f"lat_loop_rolled_{k}") - t * gpu_iter for k, t in (("uniform", uni), ("divergent", div))}
    assert rest["uniform"] == pytest.approx(69.0, abs=0.5) and rest["divergent"] == pytest.approx(157.9, abs=0.5)
    for k, t in (("uniform", uni), ("divergent", div)):
        assert cyc(s, k) - t * sim_iter == pytest.approx(35.0, abs=0.5), k


def test_348_where_a_lone_warp_loses_its_cycles(occ):
    """One warp of the persistent kernel (2048 rays), ncu's stall counters on the H200 against the
    simulator's warp states, in cycles per warp instruction. Sibenik's primary rays: 5.19 on the GPU
    (dependency waits: wait + short scoreboard + branch resolving 2.44, long scoreboard 1.66, the issue
    cycle 1.00) against 3.73 simulated (scoreboard 2.06, memory 1.28, unit busy 0.34); the GPU also
    executes 1.13x the instructions. Raising the preset's branch latency from 4 to 20 cycles narrows the
    lone warp's gap only from 1.57x to 1.32x: branches are one part of it."""
    meas, sim = occ
    b = OS.single_breakdown(meas, sim)
    assert len(b) == 3
    s1 = b["sibenik/1/persistent@1x32"]
    assert s1["gpu_cycles_per_inst"] == pytest.approx(5.19, abs=0.01) and s1["sim_cycles_per_inst"] == pytest.approx(3.73, abs=0.01)
    assert s1["gpu"]["dependency"] == pytest.approx(2.44, abs=0.01) and s1["gpu"]["memory"] == pytest.approx(1.66, abs=0.01)
    assert s1["sim"]["dependency"] == pytest.approx(2.06, abs=0.01) and s1["sim"]["memory"] == pytest.approx(1.28, abs=0.01)
    for c, v in b.items():  # more cycles per instruction in both groups, and more instructions
        assert v["gpu"]["dependency"] > v["sim"]["dependency"] and v["gpu"]["memory"] > v["sim"]["memory"], c
        assert 1.12 < v["gpu_over_sim_insts"] < 1.18, c
    wi = sim["branch_latency_whatif"]
    ratio = {bl: (meas["single"]["sibenik/1/persistent@1x32"]["kernel_ms"] - OS.LAUNCH_OVERHEAD_MS)
             / wi[bl]["sibenik/1/persistent@1x32"]["kernel_ms"] for bl in ("8", "12", "20")}
    assert ratio["8"] > ratio["12"] > ratio["20"] > 1.3 and ratio["20"] == pytest.approx(1.325, abs=0.01)


def test_349_fitted_branch_costs_move_the_primary_ray_error_little(occ):
    """calibrate-branches: taken_branch_latency 14 gives the twin of lat_loop_rolled the GPU's 28
    cycles per inner iteration exactly (4 gives 18); divergent_branch_latency 20 then fits the divergent
    launches within 1.2%. With both, the lone traversal warp's gap falls only from 1.57x to 1.48x, and on
    the whole card the persistent kernel's error moves from +46% to +41% (Sibenik primary rays, 2 blocks
    per SM), +28% to +30% (32 blocks), +19% to +15% (Conference, 32), -4% to -5% (Sibenik generation 3,
    32): a what-if, the presets keep branch_latency alone."""
    meas, sim = occ
    cal = sim["branch_calibration"]
    assert cal["gpu_inner_iteration"] == pytest.approx(28.0, abs=0.01)
    assert (cal["taken_branch_latency"], cal["divergent_branch_latency"]) == (14, 20)
    assert cal["sim_inner_iteration_by_taken"]["14"] == pytest.approx(28.0, abs=0.01)
    for k in ("divergent", "divergent_base8"):
        g = meas["loop"][f"lat_loop_rolled_{k}"]["cycles_per_outer_iteration"]
        assert cal["loop"][k] / g - 1 == pytest.approx(0.0, abs=0.013), k
    lone = (meas["single"]["sibenik/1/persistent@1x32"]["kernel_ms"] - OS.LAUNCH_OVERHEAD_MS) \
        / cal["single"]["sibenik/1/persistent@1x32"]["kernel_ms"]
    assert lone == pytest.approx(1.484, abs=0.005)
    g = meas["configs"]
    err = {c: v["mrays_per_s"] / g[c]["mrays_per_s"] - 1 for c, v in cal["sweep"].items()}
    assert all(v["validated"] for v in cal["sweep"].values())
    assert err["sibenik/1/persistent@2"] == pytest.approx(0.408, abs=0.005)
    assert err["sibenik/1/persistent@32"] == pytest.approx(0.295, abs=0.005)
    assert err["conference/1/persistent@32"] == pytest.approx(0.148, abs=0.005)
    assert err["sibenik/3/persistent@32"] == pytest.approx(-0.050, abs=0.005)


def test_350_the_ports_in_loop_pointer_reload_is_on_a_lone_warps_critical_path(occ):
    """A dependent constant-bank load (LDC, the CUDA port's reload of its node pointer at the start of
    every inner step, before the IMAD.WIDE of the node's address) takes 34 SM cycles on the H200.
    Putting a 28-cycle stand-in (7 dependent iadds) on the simulated step's pointer narrows the lone
    warp's gap on Sibenik's primary rays from 1.54x to 1.39x: a program difference, like the
    instruction-class gaps, not a timing-model one."""
    meas, sim = occ
    assert meas["latency"]["lat_ldc"] == pytest.approx(34.0, abs=0.1)
    w = sim["ldc_whatif"]["gpu_over_sim_by_chain"]
    assert w["0"]["sibenik/1/persistent@1x32"] == pytest.approx(1.541, abs=0.005)
    assert w["7"]["sibenik/1/persistent@1x32"] == pytest.approx(1.387, abs=0.005)
    assert all(w["7"][c] < w["0"][c] for c in w["0"])


@pytest.fixture(scope="module")
def lone():
    return json.loads((RESULTS / "lone_warp_regions_study_step.json").read_text())


def test_351_the_lone_warps_gap_is_in_the_traversal_step(lone):
    """Where one warp's time goes, by region (occupancy_sweep.py lone-warp-regions): ncu's warp-state
    samples per SASS instruction (one per 32 cycles, results/h100/ncu/single_warp_source_counters_
    sampling32.tgz, the H100) against the simulator's per-instruction warp cycles of the same launch.
    Sibenik's primary rays: 2821 inner steps on both sides; the GPU spends 303.1 cycles per step, the
    simulator 187.5 (1.62x) for 1.11x the instructions (187,763 / 169,761 warp instructions)."""
    c = lone["configs"]["sibenik/1/persistent@1x32"]
    g, s = c["gpu"], c["sim"]
    assert c["validated"] and g["steps"] == s["steps"] == 2821 and g["samples"] == 34186
    assert g["regions"]["traversal"]["cycles"] / g["steps"] == pytest.approx(303.05, abs=0.01)
    assert s["regions"]["traversal"]["cycles"] / s["steps"] == pytest.approx(187.48, abs=0.01)
    assert (g["regions"]["traversal"]["warp_insts"], s["regions"]["traversal"]["warp_insts"]) == (187763, 169761)
    # the regions partition the warp's cycles: the GPU's samples scale to its 1,093,947 warp cycles, the
    # simulator's per-instruction cycles sum to its launch (705,317 cycles, the last issue one before)
    assert g["warp_cycles"] == 1093947 and sum(v["cycles"] for v in g["regions"].values()) == pytest.approx(1093947)
    assert sum(v["cycles"] for v in s["regions"].values()) == s["warp_cycles"] == s["cycles"] - 1 == 705316
    # the traversal loop's instructions add up to the region
    for side in (g, s):
        assert sum(row[3] for row in side["traversal_loop"]) * side["steps"] == \
            pytest.approx(side["regions"]["traversal"]["cycles"], rel=1e-9)
    # itemized (cycles per step at the instruction that waits): the port's constant-bank reload of the
    # node pointer (LDC 5.1, then IMAD.WIDE waiting for it 23.9); two L1 round trips, because nvcc
    # loads the second child's box after computing the first's (first FFMA 43.6, the second box's 34.8);
    # the back edge's compare and branch 27.0. The simulated step issues its four loads together:
    # one round trip (its first ffma waits 32.4 after the last load)
    gl = {row[0]: row[3] for row in g["traversal_loop"]}
    assert (gl[0x790], gl[0x7b0]) == (pytest.approx(5.13, abs=0.01), pytest.approx(23.86, abs=0.01))
    assert (gl[0x7f0], gl[0x8b0]) == (pytest.approx(43.62, abs=0.01), pytest.approx(34.80, abs=0.01))
    assert gl[0xbb0] + gl[0xbc0] == pytest.approx(27.02, abs=0.01)
    loads = [row for row in s["traversal_loop"] if row[1].startswith("ld.ro")]
    assert len(loads) == 4 and s["traversal_loop"][s["traversal_loop"].index(loads[-1]) + 1][3] == \
        pytest.approx(32.4, abs=0.05)
    # intersection and the rest: smaller gaps (Sibenik primary 1.40x, generation 3 1.00x)
    ratio = {k: v["gpu"]["regions"]["intersection"]["cycles"] / v["sim"]["regions"]["intersection"]["cycles"]
             for k, v in lone["configs"].items()}
    assert ratio["sibenik/1/persistent@1x32"] == pytest.approx(1.40, abs=0.01)
    assert ratio["sibenik/3/persistent@1x32"] == pytest.approx(1.00, abs=0.01)


def test_352_the_gpu_side_is_recomputed_from_the_committed_profile(lone, tmp_path):
    """The GPU columns of lone_warp_regions_study_step.json follow from the committed ncu CSVs alone."""
    import tarfile
    with tarfile.open(RESULTS / "ncu" / lone["source"]) as tf:
        tf.extractall(tmp_path, filter="data")
    for c, v in lone["configs"].items():
        scene, gen = c.split("/")[:2]
        src = next(tmp_path.rglob(f"src_{scene}_{gen}.csv"))
        g = OS.gpu_region_cycles(OS.sass_source_rows(src),
                                 OS.raw_metric(src.with_name(f"raw_{scene}_{gen}.csv"), "smsp__warps_active.sum"))
        assert g["steps"] == v["gpu"]["steps"]
        for r, x in g["regions"].items():
            assert x["cycles"] == pytest.approx(v["gpu"]["regions"][r]["cycles"], rel=1e-12)


def _no_sibenik():
    from traversal_programs.scenes import shared_scene_path
    return shared_scene_path("sibenik") is None


@pytest.mark.skipif(_no_sibenik(), reason="the shared Sibenik scene is absent (set SIMT_SIM_SCENES)")
@pytest.mark.parametrize("name, port_schedule", [("lone_warp_regions_study_step.json", False),
                                                 ("lone_warp_regions.json", True)])
def test_353_the_simulated_side_is_reproduced(name, port_schedule):
    """The simulator's per-instruction warp cycles of the lone warp, run again, equal the committed ones:
    the diagnosis' (the study's step on the H100 preset before it had the measured knobs and the
    footprint chase's L2 latency: BEFORE_KNOBS) and the adopted model's (the port's step and triangle
    test, the preset as it was then: without the L1 data stage, DATA_STAGE_OFF)."""
    from simt_sim.config import preset
    from traversal_programs import depth_first as DF

    lone = json.loads((RESULTS / name).read_text())
    meas = json.loads((RESULTS / "occupancy_measured.json").read_text())
    c = "sibenik/1/persistent@1x32"
    cfg = preset("H100").with_(n_sm=1, **(OS.DATA_STAGE_OFF if port_schedule else OS.BEFORE_KNOBS))
    st, _ = OS._lone_warp_launch(c, meas["single"][c], cfg, port_schedule=port_schedule,
                                 port_triangle_test=port_schedule)
    assert lone.get("port_triangle_test", False) is port_schedule
    sim = OS.sim_region_cycles(st, DF.build_kernel(OS.KERNEL, two_operand_minmax=True, port_schedule=port_schedule,
                                                   port_triangle_test=port_schedule))
    assert sim == lone["configs"][c]["sim"]


def test_354_docs_table_is_up_to_date(lone):
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert OS.doc_block(text, OS.LONE_DOC_BEGIN, OS.LONE_DOC_END).strip() == OS.region_table(lone).strip()
    adopted = json.loads((RESULTS / "lone_warp_regions.json").read_text())
    assert OS.doc_block(text, OS.LONE_ADOPTED_BEGIN, OS.LONE_ADOPTED_END).strip() == OS.region_table(adopted).strip()


def test_360_the_adopted_model_accounts_for_the_lone_warps_step():
    """lone_warp_regions.json: the same ncu samples against the adopted model (the port's step order and
    triangle test, the preset's measured costs and the footprint chase's L2 latency, 284). The traversal
    step: GPU 303.1 / 305.4 / 609.7 cycles against 298.1 / 296.4 / 600.1 simulated on Sibenik's and
    Conference's primary rays and Sibenik's generation 3 (the study's step: 187.5 on Sibenik's primary
    rays; with the L2 latency of 378, generation 3 took 709.9), for 1.04-1.07x the GPU's instructions.
    The intersection is 1.12-1.35x faster in the simulator (1.29-1.54x with the study's triangle test),
    for 1.10-1.12x the GPU's instructions (1.30-1.47x)."""
    lone = json.loads((RESULTS / "lone_warp_regions.json").read_text())
    assert lone["port_schedule"] is True and lone["port_triangle_test"] is True
    per_step = {c.split("/")[0] + "/" + c.split("/")[1]: (v["gpu"]["regions"]["traversal"]["cycles"] / v["gpu"]["steps"],
                                                         v["sim"]["regions"]["traversal"]["cycles"] / v["sim"]["steps"])
                for c, v in lone["configs"].items()}
    assert per_step["sibenik/1"] == pytest.approx((303.05, 298.12), abs=0.01)
    assert per_step["conference/1"] == pytest.approx((305.37, 296.39), abs=0.01)
    assert per_step["sibenik/3"] == pytest.approx((609.70, 600.09), abs=0.01)
    inter = {c: v["gpu"]["regions"]["intersection"]["cycles"] / v["sim"]["regions"]["intersection"]["cycles"]
             for c, v in lone["configs"].items()}
    assert all(1.11 <= r <= 1.36 for r in inter.values())
    assert all(v["validated"] and v["sim"]["steps"] == v["gpu"]["steps"] for v in lone["configs"].values())


@pytest.fixture(scope="module")
def port():
    return json.loads((RESULTS / "port_schedule_whatif.json").read_text())


def test_355_each_kernels_load_schedule_is_read_from_its_sass(tmp_path):
    """depth_first.PORT_LOAD_SCHEDULE (how nvcc schedules the inner step's three box loads among
    its arithmetic) is what load_schedule reads from every committed full-occupancy source page:
    nine kernels issue the three together; persistent the first child's box alone, then the second's
    and the z slabs."""
    import tarfile
    with tarfile.open(RESULTS / "ncu" / "sass_source_counters.tgz") as tf:
        tf.extractall(tmp_path, filter="data")
    seen = set()
    for src in tmp_path.rglob("src_*_*.csv"):
        stem = src.stem[len("src_"):]
        if stem.endswith("_raw"):
            continue
        kernel = stem.split("_", 2)[2]
        assert OS.load_schedule(OS.sass_source_rows(src)) == DF.PORT_LOAD_SCHEDULE[kernel], stem
        seen.add(kernel)
    assert seen == set(DF.PORT_LOAD_SCHEDULE)  # every depth-first kernel, in 4 scene-generations each


def test_356_the_ports_schedule_and_three_measured_costs_account_for_the_lone_warp(port):
    """What-if (occupancy_sweep.py port-schedule-whatif): the simulated step in the port's order
    (port_schedule_step: the node pointer reloaded per step, the persistent kernel's split box loads,
    the child indices after the test) and the three costs the device measured (a dependent LDC 34
    cycles, a taken branch 14, a divergent one 20: MEASURED_KNOBS), on the lone warps. Cycles per
    inner step on Sibenik's primary rays: GPU 303.1; simulated 187.5 (study), 196.2 (+ costs), 257.2
    (port's order), 298.5 (both). The launch's warp cycles, GPU over simulated: 1.55 -> 1.05
    (Conference 1.55 -> 1.10); on Sibenik's generation 3 the port's order overshoots (1.33 -> 0.89)."""
    assert port["lone_warp"]["knobs"] == OS.MEASURED_KNOBS == {"const_latency": 34, "taken_branch_latency": 14,
                                                                "divergent_branch_latency": 20}
    lw = port["lone_warp"]["configs"]
    s1 = lw["sibenik/1/persistent@1x32"]
    assert s1["gpu_cycles_per_step"] == pytest.approx(303.05, abs=0.01)
    per_step = {k: v["cycles_per_step"] for k, v in s1.items() if isinstance(v, dict)}
    assert per_step == pytest.approx({"study": 187.48, "study + measured knobs": 196.21, "port_schedule": 257.21,
                                      "port_schedule + measured knobs": 298.54}, abs=0.01)
    ratio = {c: {k: v["gpu_warp_cycles"] / x["warp_cycles"] for k, x in v.items() if isinstance(x, dict)}
             for c, v in lw.items()}
    assert ratio["sibenik/1/persistent@1x32"]["study"] == pytest.approx(1.551, abs=0.001)
    assert ratio["sibenik/1/persistent@1x32"]["port_schedule + measured knobs"] == pytest.approx(1.052, abs=0.001)
    assert ratio["conference/1/persistent@1x32"]["port_schedule + measured knobs"] == pytest.approx(1.096, abs=0.001)
    assert ratio["sibenik/3/persistent@1x32"]["port_schedule + measured knobs"] == pytest.approx(0.887, abs=0.001)
    assert all(x["validated"] for v in lw.values() for x in v.values() if isinstance(x, dict))


def test_357_on_the_whole_card_the_occupancy_sweeps_latency_error_goes(port):
    """The same what-if on the simulated whole card at the occupancy sweep's block counts
    (port-schedule-full), against the H100's measured Mrays/s. Study step (with the three costs) ->
    port's order (with them): Sibenik primary at 2 blocks per SM +39.5% -> -1.0%, at 32 +28.9% ->
    +15.6% (the port's order alone: +20.0%); Conference primary at 32 +14.4% -> -2.2%; Sibenik
    generation 3 at 32 -5.1% -> -7.2%."""
    err = {k: v["mrays_per_s"] / v["gpu_mrays_per_s"] - 1 for k, v in port["occupancy"].items()}
    expected = {"sibenik/1/persistent@2": (0.395, -0.010), "sibenik/1/persistent@32": (0.289, 0.156),
                "conference/1/persistent@32": (0.144, -0.022), "sibenik/3/persistent@32": (-0.051, -0.072)}
    for c, (study, ported) in expected.items():
        assert err[f"{c} study + measured knobs"] == pytest.approx(study, abs=5e-4), c
        assert err[f"{c} port_schedule + measured knobs"] == pytest.approx(ported, abs=5e-4), c
    assert err["sibenik/1/persistent@32 port_schedule"] == pytest.approx(0.200, abs=5e-4)
    assert all(v["validated"] and v["n_sm"] == 132 for v in port["occupancy"].values())


def test_358_the_full_occupancy_comparison_with_the_ports_schedule(port):
    """port-schedule-correlation: the 60 depth-first configurations on the whole card (every ray, the
    driver's blocks per SM), port_schedule_step and MEASURED_KNOBS, against the GPU's speed by events
    and over ncu's kernel duration; the study's programs are timing_simulated_study_step.json's. Within 15% of
    the kernel-time speed: 34 -> 53 of 60; primary rays 2 -> 14 of 20 (median +20.1% -> +11.6%);
    by events 32 -> 43. At the GPU's instruction count over the kernel time: primary rays 17 of 20."""
    simulated = _load("timing_simulated_study_step.json")
    corr = port["correlation"]
    assert len(corr) == 60 and all(v["validated"] and v["n_sm"] == 132 and v["knobs"] == OS.MEASURED_KNOBS
                                   for v in corr.values())
    sm = OS.port_schedule_summary(port, simulated)["by_generation"]
    within = {g: (v["study_error"]["within_15pct"], v["port_error"]["within_15pct"],
                  v["study_error_kernel_time"]["within_15pct"], v["port_error_kernel_time"]["within_15pct"])
              for g, v in sm.items()}
    assert within == {"all": (32, 43, 34, 53), 1: (1, 5, 2, 14), 2: (14, 18, 15, 20), 3: (17, 20, 17, 19)}
    assert sm[1]["study_error_kernel_time"]["median"] == pytest.approx(0.2009, abs=5e-4)
    assert sm[1]["port_error_kernel_time"]["median"] == pytest.approx(0.1156, abs=5e-4)
    ncu = _load("timing_ncu.json")
    per_inst = [v["mrays_per_s"] * v["warp_insts"] / ncu[c]["smsp__inst_executed.sum"] / v["gpu_mrays_per_s_kernel_time"]
                - 1 for c, v in corr.items() if c.split("/")[1] == "1"]
    assert sum(abs(e) <= 0.15 for e in per_inst) == 17


def test_359_port_schedule_docs_block_is_up_to_date(port):
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert OS.doc_block(text, OS.PORT_DOC_BEGIN, OS.PORT_DOC_END).strip() == \
        OS.port_schedule_table(port, _load("timing_simulated_study_step.json")).strip()


def test_361_load_orders_from_the_cubin_the_device_ran():
    """results/h100/gpu_kernels_sass.txt.gz: cuobjdump -sass of the cubin that `pack` compiles here
    (nvcc 13.0, sm_90; its registers equal the device's launch records) and the device runs. Its
    depth-first kernels have the load schedules that the ncu source pages give (PORT_LOAD_SCHEDULE).
    Batch tracing's leaf collection: the plain kernel issues the three box loads together; the
    persistent variants load the second child's box first, then the z slabs, and the first child's box
    only after 20 slab instructions (fetch 8 / 16: batch_25, batch_50) or the z slabs after 8 and the
    first child's box after 9 (fetch 0: batch_warp). The simulated collection with port_schedule
    (batch.PORT_LOAD_SCHEDULE) loads in the same order, with arithmetic before the same loads: 10 slab
    instructions (the second child's x / y: 4 ffma + 6 min / max; the SASS interleaves 8 of them before
    the z load) and 18 (its x / y and z: 6 ffma + 12 min / max; the SASS also has the first child's two
    z ffma there: 20)."""
    import gzip
    funcs = OS.cubin_sass_rows(gzip.decompress((RESULTS / "gpu_kernels_sass.txt.gz").read_bytes()).decode())
    for kernel, schedule in DF.PORT_LOAD_SCHEDULE.items():
        assert OS.load_schedule(funcs[kernel]) == schedule, kernel
    assert OS.load_schedule(funcs["batch_collect"]) == "together"
    assert OS.box_load_order(funcs["batch_collect_fetch0"]) == [("0x10", 0), ("0x20", 8), ("0x0", 9)]
    for k in ("batch_collect_fetch8", "batch_collect_fetch16"):
        assert OS.box_load_order(funcs[k]) == [("0x10", 0), ("0x20", 0), ("0x0", 20)], k
    from traversal_programs import batch as BT

    def sim_box_loads(variant):  # (offset, slab instructions before it) of the simulated step's box loads
        prog = BT.programs(variant, True, True)["collect"]
        ins = [i for i in prog.instructions() if prog.regions[i.region] == "traversal"]
        first = next(n for n, i in enumerate(ins) if i.op == "ld.ro.v4")
        out, arith = [], 0
        for i in ins[first:]:
            if i.op == "fsetp":
                return out
            if i.op == "ld.ro.v4":
                out.append((hex(i.imm), arith))
            arith += i.op in ("ffma", "fmin", "fmax", "imin", "imax")
    assert sim_box_loads("plain") == [("0x10", 0), ("0x20", 0), ("0x0", 0)]
    assert sim_box_loads("warp") == [("0x10", 0), ("0x20", 10), ("0x0", 10)]
    assert sim_box_loads("25") == sim_box_loads("50") == [("0x10", 0), ("0x20", 0), ("0x0", 18)]
    # every kernel the device timed is in the dump
    assert set(json.loads((RESULTS / "timing_measured.json").read_text())["registers"]) <= set(funcs)


def test_362_the_occupancy_sweep_on_the_adopted_model():
    """occupancy_simulated.json: the sweep again with the port's step order and the presets' measured
    costs. The latency error is gone on primary rays: Conference -2.4% to +2.7% at every k, Sibenik
    -1.5% to +6.0% at 1-16 blocks per SM and +13.8% at 32 (before: +19% to +48%); Sibenik generation 3
    is 7.3-13.5% slow at every k. The lone warps, GPU over simulated time: 1.04-1.12 on primary rays
    (before 1.55-1.59), 0.89 on Sibenik generation 3. The 32-block records equal the full-occupancy
    comparison's persistent ones of that model (timing_simulated_l2_378.json: L2 378, the study's triangle
    test; the sweep was not re-simulated with the footprint chase's L2 latency and the port's triangle test)."""
    meas, sim, before = _load("occupancy_measured.json"), _load("occupancy_simulated.json"), \
        _load("occupancy_simulated_study_step.json")
    recs = {k: v for k, v in sim.items() if "blocks_per_sm" in v}
    assert len(recs) == 18 and all(v["validated"] and v["step"] == "port_schedule" and v["knobs"] == {}
                                   for v in recs.values())
    err = {(r["config"], r["blocks_per_sm"]): r["error"] for r in OS.compare(meas, sim)}
    ks = (1, 2, 4, 8, 16, 32)
    assert all(-0.025 <= err[("conference/1/persistent", k)] <= 0.028 for k in ks)
    assert all(-0.016 <= err[("sibenik/1/persistent", k)] <= 0.061 for k in ks[:-1])
    assert err[("sibenik/1/persistent", 32)] == pytest.approx(0.138, abs=5e-4)
    assert all(-0.136 <= err[("sibenik/3/persistent", k)] <= -0.072 for k in ks)
    ratio = OS.single_ratios(meas, sim)
    assert all(1.03 <= ratio[c] <= 1.13 for c in ratio if "/1/" in c)
    assert all(ratio[c] == pytest.approx(0.89, abs=0.005) for c in ratio if "/3/" in c)
    full = _load("timing_simulated_l2_378.json")  # the same model (L2 378, the study's triangle test)
    for c in ("sibenik/1/persistent", "sibenik/3/persistent", "conference/1/persistent"):
        assert sim[f"{c}@32"]["mrays_per_s"] == full[f"{c}@132"]["mrays_per_s"]
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert OS.doc_block(text, OS.OCC_ADOPTED_BEGIN, OS.OCC_ADOPTED_END).strip() == \
        OS.adopted_table(meas, sim, before).strip()


def test_365_the_occupancy_sweep_on_the_footprint_l2_and_the_port_triangle_test():
    """occupancy_simulated_l2_284.json: the sweep on today's adopted model (the port's step order and
    triangle test, L2 284). The error no longer depends on occupancy the way the L2 378 records made it
    look: primary rays +7.9% to +17.2% (+9.7% or more at 1-16 blocks per SM; Conference +12.4% at 1 block per SM, where the events'
    10 us launch latency is 1% of the 0.92 ms launch), Sibenik generation 3 +4.5% at 1 falling to -4.9%
    at 16. So the remaining primary-ray error is present at 1-2 blocks per SM (2-4 warps per SM, latency
    bound), not a full-occupancy cost. The 32-block records equal the whole-card comparison's persistent
    ones (timing_simulated_port_test.json, the same model)."""
    meas, sim = _load("occupancy_measured.json"), _load("occupancy_simulated_l2_284.json")
    recs = {k: v for k, v in sim.items() if "blocks_per_sm" in v}
    assert len(recs) == 18 and all(v["validated"] and v["port_triangle_test"] and v["knobs"] == {}
                                   and v["config"] == {"l2_hit_latency": 284, "dram_latency": 500}
                                   for v in recs.values())
    err = {(r["config"], r["blocks_per_sm"]): r["error"] for r in OS.compare(meas, sim)}
    ks = (1, 2, 4, 8, 16, 32)
    primary = [err[(c, k)] for c in ("conference/1/persistent", "sibenik/1/persistent") for k in ks]
    assert min(primary) == pytest.approx(0.079, abs=5e-4) and max(primary) == pytest.approx(0.172, abs=5e-4)
    assert err[("conference/1/persistent", 1)] == pytest.approx(0.124, abs=5e-4)
    gen3 = [err[("sibenik/3/persistent", k)] for k in ks]
    assert gen3[0] == pytest.approx(0.045, abs=5e-4) and min(gen3) == pytest.approx(-0.049, abs=5e-4)
    full = _load("timing_simulated_port_test.json")  # the same model (before the ports' ray setup)
    for c in ("sibenik/1/persistent", "sibenik/3/persistent", "conference/1/persistent"):
        assert sim[f"{c}@32"]["mrays_per_s"] == full[f"{c}@132"]["mrays_per_s"]
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert OS.doc_block(text, OS.OCC_CURRENT_BEGIN, OS.OCC_CURRENT_END).strip() == OS.sweep_table(
        meas, {"L2 378, study's triangle test": _load("occupancy_simulated.json"),
               "L2 284, port's triangle test": sim}).strip()


def test_366_the_ports_ray_setup_and_triangle_pointer_reload_on_the_lone_warps():
    """lone_warp_regions_ray_setup.json: the lone warps with the two further program options read from
    the cubin (not adopted for the whole card yet): the port's ray setup (three IEEE reciprocals one
    after another) and its per-triangle re-read of the triangle pointer. GPU over simulated cycles: fetch
    / other 1.37-1.44 -> 1.17-1.28 (instructions 1.41-1.49 -> 1.04-1.05), intersection 1.12-1.35 ->
    1.08-1.24 (instructions 1.10-1.12 -> 1.07-1.08); the traversal step is unchanged (GPU 303.1 / 305.4 /
    609.7 against 298.1 / 296.4 / 600.1). Whole launch: 1.035-1.083 (1.04-1.13 before)."""
    lone = json.loads((RESULTS / "lone_warp_regions_ray_setup.json").read_text())
    before = json.loads((RESULTS / "lone_warp_regions.json").read_text())
    assert lone["port_triangle_test"] and lone["port_ray_setup"] and lone["port_tris_reload"]
    assert all(v["validated"] and v["sim"]["steps"] == v["gpu"]["steps"] for v in lone["configs"].values())

    def ratio(res, region, what="cycles"):
        return {c: v["gpu"]["regions"][region][what] / v["sim"]["regions"][region][what]
                for c, v in res["configs"].items()}
    fetch, inter = ratio(lone, "fetch / other"), ratio(lone, "intersection")
    assert min(fetch.values()) == pytest.approx(1.17, abs=0.005) and max(fetch.values()) == pytest.approx(1.28, abs=0.005)
    assert min(inter.values()) == pytest.approx(1.08, abs=0.005) and max(inter.values()) == pytest.approx(1.24, abs=0.005)
    assert all(1.035 <= r <= 1.05 for r in ratio(lone, "fetch / other", "warp_insts").values())
    assert all(1.065 <= r <= 1.08 for r in ratio(lone, "intersection", "warp_insts").values())
    assert all(1.365 <= r <= 1.44 for r in ratio(before, "fetch / other").values())
    for c, v in lone["configs"].items():
        assert v["sim"]["regions"]["traversal"]["cycles"] == pytest.approx(
            before["configs"][c]["sim"]["regions"]["traversal"]["cycles"], rel=1e-3)
    whole = {c: sum(r["cycles"] for r in v["gpu"]["regions"].values()) /
             sum(r["cycles"] for r in v["sim"]["regions"].values()) for c, v in lone["configs"].items()}
    assert min(whole.values()) == pytest.approx(1.035, abs=0.005) and max(whole.values()) == pytest.approx(1.083, abs=0.005)


def test_384_the_compilers_stall_counts():
    """results/h100/sass_control.json.gz (experiments/sass_control.py decode, from the device-built
    cubin): every timed kernel's instructions with their control codes, matched to the committed
    listing by address. nvcc waits 4 cycles after FFMA, FADD, FMNMX and LOP3 before an instruction that
    reads their result (the H100 preset's alu_latency), 5-6 after the IMAD family, VIADD, SEL / FSEL and
    LEA (the preset's mul_latency is 4), and 13 between an ISETP and the branch on its predicate."""
    import sass_control as SC

    res = SC.load(str(RESULTS / "sass_control.json.gz"))
    listing = SC.sass_listing(__import__("gzip").open(RESULTS / "gpu_kernels_sass.txt.gz", "rt").read())
    ww = res["kernels"]["while_while"]
    assert len(ww) == len(listing["while_while"]) and [r["addr"] for r in ww] == sorted(listing["while_while"])
    row = {r["addr"]: r for r in ww}
    assert row[0x170]["sass"].startswith("ISETP.GT.U32.AND P0") and row[0x170]["stall"] == 13
    assert row[0x180]["sass"] == "@P0 BRA 0x1d0"
    # the loads set a write barrier that their consumers wait on (fixed-latency results set none)
    assert row[0xd0]["sass"].startswith("LDG.E.128") and row[0xd0]["write_barrier"] != 7
    dep = SC.dependent_stalls(res)
    mode = {m: c.most_common(1)[0][0] for m, c in dep.items() if sum(c.values()) >= 20}
    assert all(mode[m] == 4 for m in ("FFMA", "FADD.FTZ", "FMNMX", "LOP3.LUT"))
    assert all(mode[m] in (5, 6) for m in ("IMAD.WIDE", "IMAD", "VIADD", "FSEL", "SEL", "LEA", "IMAD.IADD.U32"))
    assert dep["FFMA"][4] == 320 and sum(dep["FFMA"].values()) == 344


def test_385_grid_samples_on_the_whole_card_and_the_lone_warp():
    """timing_simulated_warp_states.json: while-while and dynamic fetch 50% on the whole card rerun after
    the warp-state samples were put on a grid (2026-12-24). Cycles and instruction counts are those of
    timing_simulated.json (sampling changes no timing); the `selected` share is now each warp's issue
    rate: issued scheduler-cycles / resident warp-cycles (sibenik/1/while_while 81.26 M issue slots over
    about 1.1 G warp-cycles, 0.07), where the old rule gave 0.01 against ncu's 0.07. On primary rays
    the simulated `unit_busy` share falls from 0.50 to 0.13 (ncu's math_pipe_throttle 0.17) and
    `not_selected` rises from 0.03 to 0.38 (ncu 0.28).
    occupancy_single_grid_samples.json: the lone warps of the persistent kernel with the current model
    and grid samples: the issue cycle is 0.90-1.01 per warp instruction (ncu: 1.00; the old rule 0.16)."""
    new = _load("timing_simulated_warp_states.json")
    current = _load("timing_simulated.json")
    old = _load("timing_simulated_pre_vote.json")  # every record sampled by the old rule
    # the 12 of the stall table, and since the evening run the other 32 depth-first configurations of
    # generations 1 and 2 (both scenes, 8 kernels each), on the device's CPUs with this stop's engine; the
    # 30 of them with postpone slots are the ports' warp vote's records since (test_389), the very records
    # of timing_simulated.json
    assert len(new) == 44 and all(v["validated"] and v["n_sm"] == 132 for v in new.values())
    assert sum(k.split("/")[1] in "12" for k in new) == 40
    assert sum(v.get("port_warp_vote", False) for v in new.values()) == 30
    for k, v in new.items():
        assert v["cycles"] == current[k]["cycles"] and v["warp_insts"] == current[k]["warp_insts"], k
        if not v.get("port_warp_vote"):
            assert v["cycles"] == old[k]["cycles"], k
        ws = v["warp_states"]
        share = ws["selected"] / sum(ws.values())
        issue_rate = v["scheduler_states"]["issued"] / sum(ws.values())  # issue slots per resident warp-cycle
        assert share == pytest.approx(issue_rate, rel=0.03), k
        assert old[k]["stall_groups"]["selected"] < 0.5 * v["stall_groups"]["selected"], k
    s1 = new["sibenik/1/while_while@132"]["stall_groups"]
    assert s1["selected"] == pytest.approx(0.07, abs=0.005) and s1["unit_busy"] == pytest.approx(0.13, abs=0.005)
    assert s1["not_selected"] == pytest.approx(0.38, abs=0.005)
    assert old["sibenik/1/while_while@132"]["stall_groups"]["unit_busy"] == pytest.approx(0.50, abs=0.005)
    # per generation, over every depth-first configuration with grid samples (the generated block's last
    # stall table): primary rays (20) not_selected 0.24 GPU / 0.38 simulated, scoreboard 0.25 / 0.16
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert "| 1 (20) | 0.26 / 0.26 | 0.25 / 0.16 | 0.15 / 0.12 | 0.24 / 0.38 | 0.07 / 0.07 |" in text
    meas = _load("occupancy_measured.json")
    lone = OS.single_breakdown(meas, _load("occupancy_single_grid_samples.json"))
    assert len(lone) == 3
    for c, v in lone.items():
        assert 0.89 < v["sim"]["issue"] < 1.02 and v["gpu"]["issue"] == pytest.approx(1.0, abs=0.001), c
    s = lone["sibenik/1/persistent@1x32"]
    # cycles per simulated warp instruction: dependency 2.14, memory 2.24, unit busy 0.11, issue 0.98
    assert s["sim_cycles_per_inst"] == pytest.approx(5.46, abs=0.01)
    assert s["sim"]["dependency"] == pytest.approx(2.14, abs=0.01) and s["sim"]["memory"] == pytest.approx(2.24, abs=0.01)


def test_386_branch_issue_delay_what_if():
    """nvcc waits 11-13 cycles before most sm_90 branches (sass_control.json.gz: the instruction ahead
    of 14 of while-while's 23 BRAs has a stall count of 11-13). As a what-if, branch_issue_delay 13 holds
    every guarded bra 13 cycles behind its warp's previous instruction; taken_branch_latency 5 (for 14)
    then leaves the fitted loop twin exactly where the measured 28 cycles per iteration put it (the
    simulator's loops end in an unguarded back-edge, which nvcc's rotated loops do not have, so the fit
    moves from the back-edge to the exit test). On the 8-SM shares of five configurations
    (timing_simulated_8sm_branch_delay.json against timing_simulated_8sm.json) the cycles move by
    -3.7% to +3.2%: the compiler's branch waits are not the missing cost either. Not adopted."""
    import sass_control as SC

    rows = SC.load(str(RESULTS / "sass_control.json.gz"))["kernels"]["while_while"]
    ahead = [rows[i - 1]["stall"] for i, r in enumerate(rows) if r["sass"].split()[0].endswith("BRA")
             or (len(r["sass"].split()) > 1 and r["sass"].split()[1] == "BRA")]
    assert len(ahead) == 23 and sum(11 <= s <= 13 for s in ahead) == 14
    base = OS.simulate_loop(None, taken=14, divergent=20)
    delayed = OS.simulate_loop(None, taken=5, divergent=20, knobs={"branch_issue_delay": 13})
    assert {k: v["cycles"] for k, v in delayed.items()} == {k: v["cycles"] for k, v in base.items()}
    assert (base["uniform_base8"]["cycles_per_outer_iteration"] - base["uniform"]["cycles_per_outer_iteration"]) / 8 \
        == pytest.approx(28.0, abs=0.01)
    new, old = _load("timing_simulated_8sm_branch_delay.json"), _load("timing_simulated_8sm.json")
    assert len(new) == 5
    moves = {k: v["cycles"] / old[k]["cycles"] - 1 for k, v in new.items()}
    assert all(v["overrides"] == {"branch_issue_delay": 13, "taken_branch_latency": 5}
               for v in new.values())
    assert min(moves.values()) == pytest.approx(-0.037, abs=0.001) and max(moves.values()) == pytest.approx(0.032, abs=0.001)
