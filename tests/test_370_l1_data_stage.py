"""The L1 data stage (issue 12, 2026-12-24): what the device machine's H200 measured
(experiments/l1_latency_bench.py measure-data and measure-sm, committed JSON), that the Hopper
presets' data stage reproduces it (simulate-data / simulate-sm, committed JSON, one record run
again here), and that the docs tables are what the files give."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "h100"
sys.path.insert(0, str(ROOT / "experiments"))
import l1_latency_bench as LB  # noqa: E402


def _load(name):
    return json.loads((RESULTS / name).read_text())


def _cyc(results, key):
    return results[key]["cycles_per_load_median"]


def test_371_the_gpu_returns_a_word_per_lane_per_cycle_whatever_the_lanes():
    m = _load("l1_data_measured_h200.json")
    assert m["device"] == "NVIDIA H200" and m["n_sm"] == 132 and m["iters"] == 256
    r = m["results"]
    assert len(r) == len(LB.DATA_WIDTHS) * len(LB.DATA_MASKS) * len(LB.DATA_WARPS)
    for key, v in r.items():  # every launch had the warps per SM it asked for
        assert v["warps_on_sm_min"] == v["warps_on_sm_max"] == v["warps_per_sm"], key
    # 64 warps per SM, one sector per request: cycles per request = width / 4 for every lane mask,
    # 1 active lane or 32 (4-B loads: issue-bound at about one per cycle)
    for width, per_request in ((4, 0.97), (8, 1.90), (16, 4.02)):
        got = [_cyc(r, LB.data_key(width, mask, 64)) / 64 for mask in LB.DATA_MASKS]
        assert max(got) - min(got) < 0.03 and got[0] == pytest.approx(per_request, abs=0.02)
    # one warp: a 16-B load's latency grows 2 cycles per further quarter-warp with an active lane
    # (lanes 0-7 / 0-15 / all four quarters), an 8-B one's per further half-warp
    w1 = {(w, mk): _cyc(r, LB.data_key(w, mk, 1)) for w in LB.DATA_WIDTHS for mk in LB.DATA_MASKS}
    assert w1[16, 0x000000FF] == pytest.approx(58.7, abs=0.05)
    assert w1[16, 0x0000FFFF] - w1[16, 0x000000FF] == pytest.approx(2.0, abs=0.1)
    assert w1[16, 0xFFFFFFFF] - w1[16, 0x000000FF] == pytest.approx(6.0, abs=0.1)
    assert w1[16, 0x01010101] == pytest.approx(w1[16, 0xFFFFFFFF], abs=0.1)  # one lane per quarter: four
    assert w1[8, 0xFFFFFFFF] - w1[8, 0x0000FFFF] == pytest.approx(2.0, abs=0.1)
    # 4-B loads: one group whatever the mask
    assert max(w1[4, mk] for mk in LB.DATA_MASKS) - min(w1[4, mk] for mk in LB.DATA_MASKS) < 0.2


def test_372_the_data_stage_reproduces_the_chase():
    m, s = (json.loads(f.read_text()) for f in LB.DATA_FILES)
    assert s["preset"] == "H200" and s["results"].keys() == m["results"].keys()
    mr, sr = m["results"], s["results"]
    # 8- and 16-B loads: within 4% at one warp and at 64 warps per SM (the stage's rate; 8-B at 64
    # warps within 6%: 128 against 122), and the 16-B ones within 2% at 32 as well
    for w in (8, 16):
        for mk in LB.DATA_MASKS:
            for n in (1, 64):
                k = LB.data_key(w, mk, n)
                assert _cyc(sr, k) == pytest.approx(_cyc(mr, k), rel=0.06 if (w, n) == (8, 64) else 0.04), k
            k = LB.data_key(16, mk, 32)
            assert _cyc(sr, k) == pytest.approx(_cyc(mr, k), rel=0.02), k
    # what the model does not reproduce: the GPU queues 4-B loads (one group, one word) more at 32-64
    # warps per SM, 59-62 cycles against 46-48 (GTO runs the first block's warps ahead of the second's;
    # the GPU interleaves them), and 8-B ones at 32 warps (74-76 against 65.5)
    assert all(_cyc(sr, LB.data_key(4, mk, 64)) < 0.8 * _cyc(mr, LB.data_key(4, mk, 64)) for mk in LB.DATA_MASKS)
    # one record run again: a 16-B load of lanes 0-7, one warp (iters as committed)
    again = LB.simulate_data_one(s["preset"], 16, 0x000000FF, 1, s["iters"])
    assert again == sr[LB.data_key(16, 0x000000FF, 1)]


def test_373_the_occupancy_chase_on_the_whole_card():
    m, s = (json.loads(f.read_text()) for f in LB.SM_FILES)
    assert m["device"] == "NVIDIA H200" and s["preset"] == "H200" and s["results"].keys() == m["results"].keys()
    mr, sr = m["results"], s["results"]
    # from L1 (the "hit" table), 16-B broadcasts: 4.0 SM cycles per request at 32 and 64 warps per SM
    # on the GPU for k = 1, 2 and 4 lines alike, and in the model (the tag stage alone gave 72 for
    # k = 1, 2: 64 warps x 1-2 lines)
    for k in LB.SM_LINES:
        for n in (32, 64):
            key = LB.sm_key("hit", k, n)
            assert _cyc(mr, key) / n == pytest.approx(4.1 if n == 32 else 4.04, abs=0.05), key
            assert _cyc(sr, key) == pytest.approx(_cyc(mr, key), rel=0.03), key
    # from L2 (the "miss" table): 307-335 cycles per load up to 32 warps on the GPU (415 at 64 warps of
    # 4 lines), the model within 5% where k lines x warps <= 64 per SM; beyond, its L2 banks queue: a
    # request's groups read one sector of consecutive 128-B lines, and bank = 32-B line mod 60 puts
    # 128-B-strided sectors on 15 of the H200 preset's 60 banks (the GPU hashes addresses to its L2
    # slices), so 2 x 64 and 4 x 32 lines take 475 cycles, 4 x 64 948 (GPU 334-415)
    for key, v in mr.items():
        if v["table"] == "miss" and v["lines"] * v["warps_per_sm"] <= 64:
            assert _cyc(sr, key) == pytest.approx(_cyc(mr, key), rel=0.05), key
    assert _cyc(sr, LB.sm_key("miss", 4, 32)) > 1.3 * _cyc(mr, LB.sm_key("miss", 4, 32))
    assert _cyc(sr, LB.sm_key("miss", 4, 64)) > 2.0 * _cyc(mr, LB.sm_key("miss", 4, 64))


def test_374_docs_tables_are_the_files():
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()

    def block(begin, end):
        return text.split(begin)[1].split(end)[0].strip()
    assert block(*LB.DATA_DOC) == LB.table_data(*LB.DATA_FILES).strip()
    assert block(*LB.SM_DOC) == LB.table_sm(*LB.SM_FILES).strip()


def test_375_the_two_l1_stage_models_part_on_the_mixed_chase():
    """chase_mix on the simulator, 64 warps per SM, a divergent 4-B load over 4 lines beside a 16-B
    broadcast per trip. One stage (l1_data_stage_pipelined False) holds each load max(lines, words):
    4 + max(1, 4) = 8 cycles per trip and warp; a pipelined data stage sums each stage apart, the tag
    stage 4 + 1 = 5 lines and the data stage 1 + 4 = 5 words: 5. Alone each chain is the same in both."""
    per_warp = {}
    for pipelined in (False, True):
        for mode, lines in (("both", 4), ("a", 4), ("b", 1)):
            r = LB.simulate_mix_one("H200", mode, 16, lines, 64, l1_data_stage_pipelined=pipelined)
            per_warp[pipelined, mode] = r["cycles_per_trip_median"] / 64
    assert per_warp[False, "both"] == pytest.approx(8.0, abs=0.05)
    assert per_warp[True, "both"] == pytest.approx(5.0, abs=0.05)
    for mode, cycles in (("a", 4.0), ("b", 4.0)):  # 4 lines; 4 words
        assert per_warp[False, mode] == pytest.approx(cycles, abs=0.05) and \
            per_warp[True, mode] == pytest.approx(cycles, abs=0.05)


def test_376_the_pipelined_data_stage_on_the_whole_card():
    """The data stage pipelined beside the tag stage (the H100 preset from 2026-12-24 11:00 until the
    mixed chase measured it, test_377: timing_simulated_pipelined.json) against the one-stage records
    (timing_simulated_pre_vote.json, the presets' own with the same programs: the ports' warp vote came
    after, test_389): every record validated, the docs block what the files
    give, and the L1's busier stage closer to ncu's L1TEX throughput with the pipelined stage (median
    absolute difference over the profiled configurations: one stage 0.085, pipelined 0.030, largest
    0.220 against 0.088), which the chase shows is not how the L1 times its requests."""
    import gpu_timing_correlation as G
    from simt_sim.config import H100, H200

    assert not H100.l1_data_stage_pipelined and not H200.l1_data_stage_pipelined
    one, pipe = _load("timing_simulated_pre_vote.json"), _load("timing_simulated_pipelined.json")
    assert set(pipe) == set(one) and len(pipe) == 84
    assert all(r["validated"] and r["config"]["l1_data_stage_pipelined"] for r in pipe.values())
    assert not any(r["config"].get("l1_data_stage_pipelined") for r in one.values())
    # kernels whose warps hold fixed rays execute the same instructions under either timing model
    fixed = [k for k in pipe if k.split("/")[2].split("@")[0] in ("while_while", "if_if", "speculative_1",
                                                                  "speculative_2", "speculative_3")]
    assert len(fixed) == 30 and all(pipe[k]["warp_insts"] == one[k]["warp_insts"] for k in fixed)
    n = _load("timing_ncu.json")
    f0, f1 = G.l1_stage_fit(n, one), G.l1_stage_fit(n, pipe)
    assert f0["compared"] == f1["compared"] == 66
    assert f0["median_abs_diff"] == pytest.approx(0.085, abs=0.005)
    assert f1["median_abs_diff"] == pytest.approx(0.030, abs=0.003) and f1["max_abs_diff"] < f0["max_abs_diff"] / 2
    # the speed: within 15% by events 58 -> 60 of 84, of the queued speed 79 -> 80 (generation 3: 25 -> 28
    # of 28, generation 1: 26 -> 24), the same fastest kernel by the queued speed 2 -> 5 of 6
    m, q = _load("timing_measured.json"), _load("timing_queued_h200.json")
    rows = {r["group"]: r for r in G.adoption_rows(m, n, pipe, one, G.COMPARED_SMS, q)}
    assert {g: (r["before"]["queued_within_15pct"], r["after"]["queued_within_15pct"]) for g, r in rows.items()} == \
        {"all": (79, 80), "depth-first": (55, 56), "batch tracing": (24, 24), "generation 1": (26, 24),
         "generation 2": (28, 28), "generation 3": (25, 28)}
    assert (rows["all"]["before"]["within_15pct"], rows["all"]["after"]["within_15pct"]) == (58, 60)
    assert (G.compare(m, n, one, G.COMPARED_SMS, q)["summary"]["same_fastest_queued"],
            G.compare(m, n, pipe, G.COMPARED_SMS, q)["summary"]["same_fastest_queued"]) == (2, 5)
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    expected = G.pipelined_markdown(_load("timing_measured.json"), n, one, pipe, _load("timing_queued_h200.json"))
    assert G.doc_block(text, G.PIPE_DOC_BEGIN, G.PIPE_DOC_END).strip() == expected.strip()


def test_377_the_mixed_chase_measures_one_stage():
    """chase_mix on the H200 (l1_latency_bench.py measure-mix, l1_mix_measured_h200.json), 32 warps per
    SM: chain A a divergent 4-B load over k lines, chain B a broadcast 8- or 16-B load, one of each per
    trip. One stage holds each request max(lines, words), so a trip costs k + 4 (16 B) or k + 2 (8 B)
    cycles per warp; two pipelined stages max(k + 1, 5) or max(k + 1, 3). The GPU: k + 4 and k + 2
    within 1.5% for k = 2..16 (mix8 k=2: 4.05), so the Hopper presets keep one stage."""
    from simt_sim.config import H100, H200

    assert not H100.l1_data_stage_pipelined and not H200.l1_data_stage_pipelined
    gpu, one, pipe = (json.loads(Path(f).read_text())["results"] for f in LB.MIX_FILES)
    assert json.loads(Path(LB.MIX_FILES[2]).read_text())["overrides"] == {"l1_data_stage_pipelined": True}
    per_warp = lambda r, kernel, k: r[LB.mix_key(kernel, k, 32)]["cycles_per_trip_median"] / 32  # noqa: E731
    for kernel, words in (("mix16", 4), ("mix8", 2)):
        for k in (2, 4, 8, 16):
            g = per_warp(gpu, kernel, k)
            assert g == pytest.approx(k + words, rel=0.015), (kernel, k)  # e.g. mix16 k=4: 8.04
            assert per_warp(one, kernel, k) == pytest.approx(k + words, abs=0.05)
            # (mix8 k=2 pipelined: 3 cycles of issue, 3.09: near the warps' latency bound)
            assert per_warp(pipe, kernel, k) == pytest.approx(max(k + 1, words + 1), abs=0.1)
            assert g - per_warp(pipe, kernel, k) > 0.9  # the pipelined model is a cycle or more fast
    # alone each chain costs its own max(lines, words) in both the GPU and the models: A k, B 4 or 2
    for k in (4, 8, 16):
        assert per_warp(gpu, "a", k) == pytest.approx(k, rel=0.01)
    assert per_warp(gpu, "b16", 1) == pytest.approx(4.0, rel=0.03) and per_warp(gpu, "b8", 1) > 2.0
    # every kernel held 64 warps by registers (20-24 a thread); the mixed chases' two blocks (and the
    # 1-line chain's) still ran their timed passes one after the other (overlap 0), the others side by side
    raw = json.loads(Path(LB.MIX_FILES[0]).read_text())["results"]
    assert all(v["co_resident"] and v["regs_per_thread"] <= 32 for v in raw.values() if v["warps_per_sm"] > 1)
    apart = {k for k, v in raw.items() if k.endswith("W64") and v["timed_overlap_median"] == 0.0}
    assert apart == {k for k in raw if k.startswith("mix") and k.endswith("W64")} | {"a_k1_W64"}
    assert all(v["timed_overlap_median"] > 0.85 for k, v in raw.items() if k.endswith("W64") and k not in apart)
    # 32 one-warp blocks (no __syncthreads keeps them in step) sum the same: k + 4 for 16 B
    sync = _load("l1_mix_sync_measured_h200.json")["results"]
    for k in (4, 16):
        r = sync[LB.mix_sync_key("mix16", k, 32, 1)]
        assert r["cycles_per_trip_median"] / 32 == pytest.approx(k + 4, rel=0.01) and r["timed_overlap_median"] > 0.9
    text = (ROOT / "docs" / "hardware_correlation.md").read_text()
    assert text.split(LB.MIX_DOC[0])[1].split(LB.MIX_DOC[1])[0].strip() == LB.table_mix(*LB.MIX_FILES).strip()


def test_379_the_l1_data_banks():
    """measure-bank (l1_bank_measured_h200.json): k lines per request, lane group g at word / entry
    g x stride. All in one bank (stride 0): k cycles per request and warp; spread, the busiest bank's
    words d cost d cycles until the tag lookups' T(k) ~ min(k / 2, 1 + k / 4) and the 16-B load's
    4 words take over (4-B k = 32: d = 32, 16 -> 31.95, 15.98; d <= 8 -> 9.34 = T(32) + 0.34).
    l1_bank_conflicts reproduces it within 11% where the GPU is throughput-bound; the line model charges
    k. ncu's L1TEX throughput is the data pipe's wavefronts (l1tex_breakdown_h200.json), and the
    engine's wavefront count is within 11% of them on four 8-SM shares, where the line model's stage
    is up to 40% over (l1_wavefronts_simulated.json)."""
    import l1tex_breakdown as B

    gpu, lines, banks = (json.loads(Path(f).read_text()) for f in LB.BANK_FILES)
    assert gpu["device"] == "NVIDIA H200" and banks["overrides"] == {"l1_bank_conflicts": True} and "overrides" not in lines
    per = lambda r, w, k, s, n: r["results"][LB.bank_key(w, k, s, n)]["cycles_per_load_median"] / n  # noqa: E731
    t = lambda k: min(k / 2, 1 + k / 4)  # noqa: E731
    checked = 0
    for w, cases in LB.BANK_CASES.items():
        for k, strides in cases:
            for s in strides:
                d = LB.bank_words(w, k, s)
                model = max(t(k), d, w // 4)
                g64 = per(gpu, w, k, s, 64)
                assert per(gpu, w, k, s, 32) == pytest.approx(g64, rel=0.035) or k <= 2  # throughput-bound (k=4 spread: 2.11, 2.05)
                if k <= 2 and w == 4:
                    continue  # latency-bound at 32 warps, and below a cycle at 64
                # the GPU: max(T(k), d, words), the spread rows 0.05-0.6 above T(k)
                assert -0.06 <= g64 - model <= 0.65, (w, k, s, g64, model)  # k = 32, stride 0: 31.95
                assert per(banks, w, k, s, 64) == pytest.approx(g64, rel=0.11)
                assert per(lines, w, k, s, 64) == pytest.approx(max(k, w // 4), rel=0.02)  # a cycle per line
                checked += 1
    assert checked == 33  # 4-B: 2 + 4 + 5 + 6 (k = 4 ... 32), 16-B: 2 + 2 + 4 + 4 + 4
    # ncu: the L1TEX throughput is the LSU data pipe's wavefronts in every profiled kernel
    br = _load("l1tex_breakdown_h200.json")
    assert br["device"] == "NVIDIA H200" and len(br["configs"]) == 6
    for r in br["configs"].values():
        assert r[B.THROUGHPUT] == r["l1tex__data_pipe_lsu_wavefronts.sum.pct_of_peak_sustained_elapsed"]
        assert r["l1tex__data_pipe_lsu_wavefronts.sum"] == pytest.approx(r[B.THROUGHPUT] / 100 * r["sm__cycles_elapsed.sum"],
                                                                       rel=0.01)  # one wavefront per SM cycle
    # the engine's count against ncu's, and the line model's stage cycles
    sim, ncu = _load("l1_wavefronts_simulated.json")["configs"], _load("timing_ncu.json")
    err = {k: (v["wavefronts_card"] / B.ncu_wavefronts(ncu[k]) - 1, v["stage_busy_card"] / B.ncu_wavefronts(ncu[k]) - 1)
           for k, v in sim.items()}
    assert all(abs(a) <= 0.11 for a, _ in err.values()) and max(b for _, b in err.values()) > 0.35
    assert [round(a, 2) for a, _ in err.values()] == [-0.06, -0.08, -0.09, 0.11]


def test_380_the_committed_wavefront_counts_are_the_engines():
    """l1_wavefronts_simulated.json is what the engine counts now: Sibenik's primary rays on 8 SMs
    again, hits checked, every count equal."""
    import l1tex_breakdown as B
    from traversal_programs.scenes import shared_scene_path

    if shared_scene_path("sibenik") is None:
        pytest.skip("shared scene 'sibenik' not found (../shared/scenes or $SIMT_SIM_SCENES)")

    rec = _load("l1_wavefronts_simulated.json")["configs"]["sibenik/1/while_while"]
    now = B.simulate_wavefronts("sibenik", 1, "while_while")
    assert now == rec


def test_381_the_l1_hit_latency_grows_with_a_schedulers_loads():
    """measure-load-latency (l1_load_latency_measured_h200.json): a broadcast 4-B hit chased by W warps
    per SM takes 46.6 cycles up to 8 warps, then 50.2 at 16, 53.8 at 24, 59.1 at 32, 63.1-63.5 at 40-48,
    although the SM passes a request a cycle (64 warps: 0.97 per warp). measure-smsp-latency
    (l1_smsp_latency_measured_h200.json): it is the scheduler's loads, not the SM's: 8 warps on one
    scheduler take what 32 spread over four do (58.1 against 59.0), 4 on one what 16 spread do (50.0,
    50.3), 8 spread 46.9. l1_sched_load_latency 2.07 (12.4 cycles over 6 loads in flight beyond the
    first, 8 warps a scheduler) and at most 17 (the 40-48-warp plateau): the simulated chase rises
    with it, off it stays flat; on the traversal kernels it moves the speed by -1..+3% (-4..+8% beside the
    bank model; not adopted)."""
    gpu = _load("l1_load_latency_measured_h200.json")["results"]
    g = {w: gpu[LB.data_key(4, 0xFFFFFFFF, w)]["cycles_per_load_median"] for w in LB.LOAD_WARPS}
    assert max(g[w] for w in (1, 2, 4, 8)) - min(g[w] for w in (1, 2, 4, 8)) < 0.5
    assert [round(g[w], 1) for w in (16, 24, 32, 40, 48)] == [50.2, 53.8, 59.1, 63.1, 63.5]
    assert g[64] / 64 == pytest.approx(0.97, abs=0.01)
    smsp = {k: v["cycles_per_load_median"] for k, v in _load("l1_smsp_latency_measured_h200.json")["results"].items()}
    assert smsp["8 on one"] == pytest.approx(smsp["32 spread"], abs=1.0) and smsp["8 on one"] - smsp["8 spread"] > 10
    assert smsp["4 on one scheduler"] == pytest.approx(smsp["16 spread"], abs=0.5)
    assert smsp["16 on two"] == pytest.approx(smsp["8 on one"], abs=1.0)
    on = {"l1_sched_load_latency": 2.07, "l1_sched_load_max": 17.0}
    sim = {w: LB.simulate_data_one("H200", 4, 0xFFFFFFFF, w, **on)["cycles_per_load_median"] for w in (8, 32)}
    off = LB.simulate_data_one("H200", 4, 0xFFFFFFFF, 32)["cycles_per_load_median"]
    assert off - sim[8] < 2.5 and sim[32] - sim[8] == pytest.approx(g[32] - g[8], abs=3.0)


def test_382_the_bank_model_on_all_84_at_8_sms():
    """timing_simulated_8sm.json (the presets) and timing_simulated_8sm_banks.json (l1_bank_conflicts):
    every configuration on 8 SMs with its share, validated. The bank model fits ncu's L1 throughput
    better (median absolute difference 0.153 -> 0.079), ranks better (Pearson 0.960 -> 0.978, limiter
    52 -> 54, same fastest 1 -> 2) and evens the generations out, all faster (queued medians, generation
    1 / 2 / 3: +30.1 / +17.0 / +9.1% -> +28.0 / +27.9 / +37.1%)."""
    import gpu_timing_correlation as G

    m, n, q = _load("timing_measured.json"), _load("timing_ncu.json"), _load("timing_queued_h200.json")
    out = {}
    for name in ("timing_simulated_8sm.json", "timing_simulated_8sm_banks.json"):
        sim = _load(name)
        assert len(sim) == 84 and all(r["validated"] and r["n_sm"] == 8 for r in sim.values())
        c = G.compare(m, n, sim, (8,), q)
        s = c["summary"]
        med = [float(np.median([r["speed_error_queued"] for r in c["rows"] if r["generation"] == g])) for g in (1, 2, 3)]
        out[name] = (round(G.l1_stage_fit(n, sim, 8)["median_abs_diff"], 3), round(s["pearson_mrays"], 3),
                     s["limiter_agree"], sum(v["same_fastest"] for v in s["ranking"].values()), [round(x, 3) for x in med])
    assert _load("timing_simulated_8sm_banks.json")["sibenik/1/while_while@8"]["overrides"] == {"l1_bank_conflicts": True}
    assert out == {"timing_simulated_8sm.json": (0.153, 0.96, 52, 1, [0.301, 0.17, 0.091]),
                   "timing_simulated_8sm_banks.json": (0.079, 0.978, 54, 2, [0.28, 0.279, 0.371])}
