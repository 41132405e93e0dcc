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
    simulated = _load("timing_simulated.json")
    for k, s in sim.items():
        g = run[k]
        assert g["classes"]["slab_minmax"] == s["classes"]["slab_minmax"], k
        # the functional run executes the timing run's instruction stream (whole card, every ray)
        assert s["warp_insts"] == simulated[f"{k}@132"]["warp_insts"], k
        extra = {c: g["classes"].get(c, 0) - s["classes"].get(c, 0) for c in list(SP.SASS_CLASSES) + ["other"]}
        assert extra["reconvergence"] > 0 and extra["constant_load"] > 0 and extra["int_address_move"] > 0, k
        assert extra["predicate"] < 0, k
