"""Timing fidelity against a real GPU at full occupancy, kernel by kernel (issue 12).

The traversal kernels of traversal_programs (depth_first.py: while-while, if-if, speculative 1-3,
persistent, dynamic fetch per warp / 25 / 50 / 75 %; batch.py: batch tracing with plain and
persistent leaf collection) are ported to CUDA C in experiments/gpu_kernels.cu. On the device
machine they trace the project's own BVH and rays (Sibenik and Conference, 1024x768 rays of one
view, generations 1-3), every run's hits are checked against the reference traversal, per-warp
active-lane counters give the per-step and per-test SIMT efficiency, CUDA events the speed
(median of repeated launches), and Nsight Compute the hardware counters. The simulator then runs
the same kernels on the same BVH and rays on the matching preset and reports the same metrics
under the same names; `table()` compares them (docs/hardware_correlation.md,
tests/test_330_timing_correlation.py).

    python experiments/gpu_timing_correlation.py pack DIR --wheels WHL   # CPU: code, scenes, cubin -> DIR
    bash DIR/run.sh        (= experiments/gpu_timing_run.sh, on the device: measure + every ncu pass)
    python experiments/gpu_timing_correlation.py simulate MEASURED OUT [--sms 8]   # CPU, resumes
    python experiments/gpu_timing_correlation.py table MEASURED NCU SIMULATED       # markdown + summary
    python experiments/gpu_timing_correlation.py docs       # rewrite docs/hardware_correlation.md's block
    python experiments/gpu_timing_correlation.py adopt-depth-first MEASURED NCU NEW_MEASURED NEW_NCU --note WHY
                        # a new device run's depth-first rows into the committed files (batch rows kept)

(`measure`, `ncu-pass`, `ncu-metrics`, `ncu-regex` and `ncu-parse` are the device-side steps that
run.sh calls.) Committed results: results/h100/timing_measured.json, timing_ncu.json (+ the raw
ncu CSVs under results/h100/ncu/), timing_simulated.json.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere (the device machine runs a copy)
    sys.path.insert(0, str(ROOT))
CU_SOURCE = ROOT / "experiments" / "gpu_kernels.cu"
SCENES = ("sibenik", "conference")
GENERATIONS = (1, 2, 3)
WIDTH, HEIGHT = 1024, 768
BLOCK = 64
DF_KERNELS = ("while_while", "if_if", "speculative_1", "speculative_2", "speculative_3", "persistent",
              "dynamic_fetch_warp", "dynamic_fetch_25", "dynamic_fetch_50", "dynamic_fetch_75")
# the kernels with postpone slots (the speculative step and its vote: port_warp_vote)
SPECULATIVE = {"speculative_1", "speculative_2", "speculative_3", "dynamic_fetch_warp", "dynamic_fetch_25",
               "dynamic_fetch_50", "dynamic_fetch_75"}
PERSISTENT = {"persistent", "dynamic_fetch_warp", "dynamic_fetch_25", "dynamic_fetch_50", "dynamic_fetch_75"}
# batch-tracing variant -> CUDA leaf-collection kernel (None: one thread per active ray)
BATCH = {"batch": "batch_collect", "batch_warp": "batch_collect_fetch0", "batch_25": "batch_collect_fetch8",
         "batch_50": "batch_collect_fetch16"}
BATCH_BUFFER_PER_RAY, BATCH_FIRST_LIMIT = 8, 2  # as traversal_programs.batch.trace_batch
SENTINEL = 0x76543210
STACK_WORDS = 64
SIMULATED_SMS = 8  # `simulate` runs this many SMs' share of the rays by default (docs/hardware_correlation.md)
# the comparison takes each configuration's simulation on the whole card (all 132 SMs, every ray) where
# there is one, else the 8-SM share
COMPARED_SMS = (132, SIMULATED_SMS)
# the simulated programs' slab test in two-operand min/max, as nvcc compiles the CUDA ports for sm_90
# (12 FMNMX per child box; the study's Kepler form has 3-operand vmin/vmax: 8), so that the two sides
# execute the same arithmetic instruction for instruction (depth_first.build_kernel)
TWO_OPERAND_MINMAX = True
# and the depth-first programs' inner step in the order nvcc schedules the ports' (depth_first.build_kernel's
# port_schedule: the per-step LDC of the node pointer, the recomputed -(o * idir), each kernel's box-load order
# read from its SASS); the records before it was adopted are timing_simulated_study_step.json's
PORT_SCHEDULE = True
# and the ray-triangle test as the ports' SASS runs it (build_kernel's port_triangle_test: nvcc's IEEE
# reciprocal with its range check, branch and Newton step; batch tracing's intersection re-reads the triangle
# pointer per triangle); the records before it was adopted say "port_triangle_test": false or nothing
PORT_TRIANGLE_TEST = True
# and the ray's 1/d as the ports' SASS computes it (build_kernel's port_ray_setup: three IEEE reciprocals one
# after another, each behind a range check and a branch), and the depth-first ports' reload of the triangle
# pointer inside their triangle loop (build_kernel's port_tris_reload; batch tracing's intersection kernel
# reloads it already). Adopted on 2026-12-24: the records say "port_ray_setup": true (and the depth-first ones
# "port_tris_reload": true); those from before are timing_simulated_port_test.json
# (`simulate --no-port-ray-setup --no-port-tris-reload` makes them)
PORT_RAY_SETUP = True
PORT_TRIS_RELOAD = True
# and the speculative step's vote as the ports' __any_sync(__activemask(), ...) runs it (build_kernel's
# port_warp_vote: VOTE.ANY R, PT, PT and WARPSYNC R before the vote, in the speculative and dynamic-fetch
# kernels). Adopted on 2026-12-24 evening: those records say "port_warp_vote": true; the records before are
# timing_simulated_pre_vote.json (`simulate --no-port-warp-vote` makes them)
PORT_WARP_VOTE = True
# the committed measurement of batch tracing ran gpu_kernels.cu's earlier leaf collection, the while-while
# loop batch.py had before its fix (append in the step that reaches a leaf); the port now has batch.py's
# loop, but until it is measured again batch tracing is not re-simulated (set True with a new measurement)
BATCH_PORT_CURRENT = True
TIMED_LAUNCHES = 9
# the queued timing (measure-queued): a spin kernel of SPIN_CYCLES (~100 us at 1980 MHz) ahead of each timed
# launch covers the host's launch latency (CuPy's ~10 us), so the events time the kernel as a GPU with a queue
# of launches runs it, which is what the simulator times
SPIN_CYCLES = 200_000
SPIN_SOURCE = r"""
extern "C" __global__ void spin(long long cycles)
{
    const long long t0 = clock64();
    while (clock64() - t0 < cycles) { }
}
"""
BATCH_REPEATS = 3

# Nsight Compute metrics: counts (summed over the launches of a configuration, ratios formed
# afterwards) plus a few throughput percentages. Names missing on the device's ncu are dropped
# and listed in the output.
STALL_REASONS = ("barrier", "branch_resolving", "dispatch_stall", "drain", "imc_miss", "lg_throttle",
                 "long_scoreboard", "math_pipe_throttle", "membar", "mio_throttle", "misc", "no_instruction",
                 "not_selected", "selected", "short_scoreboard", "sleeping", "tex_throttle", "wait")
LSU = [f"l1tex__t_{what}_pipe_lsu_mem_{space}_op_{op}.sum" for space, ops in
       (("global", ("ld", "st", "atom", "red")), ("local", ("ld", "st"))) for op in ops
       for what in ("sectors", "requests")]
NCU_METRICS = [
    "gpu__time_duration.sum", "smsp__inst_executed.sum", "smsp__thread_inst_executed.sum",
    "smsp__issue_active.sum", "smsp__cycles_active.sum", "smsp__warps_active.sum", "sm__cycles_elapsed.avg",
    "l1tex__t_sectors_pipe_lsu_mem_global_op_ld_lookup_hit.sum", "l1tex__t_sectors_pipe_lsu_mem_local_op_ld_lookup_hit.sum",
    "l1tex__t_sectors_lookup_hit.sum", "l1tex__t_sectors_lookup_miss.sum",
    "lts__t_sectors_lookup_hit.sum", "lts__t_sectors_lookup_miss.sum",
    "dram__bytes_read.sum", "dram__bytes_write.sum",
    "dram__throughput.avg.pct_of_peak_sustained_elapsed", "sm__throughput.avg.pct_of_peak_sustained_elapsed",
    "gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed",
    "lts__throughput.avg.pct_of_peak_sustained_elapsed", "l1tex__throughput.avg.pct_of_peak_sustained_elapsed",
    "launch__registers_per_thread", "launch__occupancy_limit_registers", "launch__grid_size",
] + LSU + [f"smsp__warps_issue_stalled_{r}.sum" for r in STALL_REASONS]
# ncu stall reasons -> the simulator's warp states (docs/metrics.md)
STALL_GROUPS = {"memory": ("long_scoreboard",), "scoreboard": ("wait", "short_scoreboard", "branch_resolving"),
                "unit_busy": ("math_pipe_throttle", "mio_throttle", "lg_throttle", "tex_throttle"),
                "selected": ("selected",), "not_selected": ("not_selected",), "barrier": ("barrier", "membar"),
                "other": ("dispatch_stall", "drain", "imc_miss", "misc", "no_instruction", "sleeping")}
SIM_STATE_GROUPS = {"memory": ("memory",), "scoreboard": ("scoreboard",), "unit_busy": ("unit_busy", "mshr", "replay"),
                    "selected": ("selected",), "not_selected": ("not_selected",), "barrier": ("barrier",)}


def configs():
    """Every (scene, generation, kernel) in measurement order."""
    return [(s, g, k) for s in SCENES for g in GENERATIONS for k in DF_KERNELS + tuple(BATCH)]


def key(scene, gen, kernel) -> str:
    return f"{scene}/{gen}/{kernel}"


def write_json_atomic(path, data) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
    os.replace(tmp, path)


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


# ---- CPU: the folder that travels to the device ----------------------------------------------------
def pack(folder: str, wheels: str | None = None) -> None:
    """Copy the project's code, the two shared scenes and the cubin compiled here into `folder`."""
    from traversal_programs.scenes import shared_scene_path

    dst = Path(folder)
    code = dst / "code"
    if code.exists():
        shutil.rmtree(code)
    for pkg in ("simt_sim", "traversal_programs", "experiments"):
        shutil.copytree(ROOT / pkg, code / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for s in SCENES:
        p = shared_scene_path(s)
        if p is None:
            raise SystemExit(f"scene {s} not found (set SIMT_SIM_SCENES)")
        (dst / "scenes" / s).mkdir(parents=True, exist_ok=True)
        shutil.copy(p, dst / "scenes" / s / p.name)
    report = subprocess.run(["nvcc", "-arch=sm_90", "-O3", "-cubin", "-Xptxas", "-v", "-o",
                             str(dst / "gpu_kernels.cubin"), str(CU_SOURCE)], capture_output=True, text=True, check=True)
    (dst / "ptxas.txt").write_text(report.stderr)
    if wheels:
        shutil.copytree(wheels, dst / "whl", dirs_exist_ok=True)
    # digests of this machine's BVH and rays: the device compares its own (numpy / numba versions
    # differ) and, where they differ, sends back the rays the simulator needs
    from traversal_programs.study import prepare
    dig = {}
    for s in SCENES:
        w = prepare(s, WIDTH, HEIGHT, 1, 1)
        dig[s] = {"digest_bvh": digest(w.bvh.nodes, w.bvh.tri_woop, w.bvh.tri_index)}
        for g in GENERATIONS:
            r = w.rays(0, g)
            dig[s][f"digest_rays{g}"] = digest(r.rays, r.reference.t, r.reference.tri)
    write_json_atomic(dst / "local_digests.json", dig)
    print(f"packed {dst}: {sum(f.stat().st_size for f in dst.rglob('*') if f.is_file()) / 2**20:.1f} MiB")


def ptxas_registers(text: str) -> dict:
    """Registers per kernel from `ptxas -v` output."""
    regs, name = {}, None
    for line in text.splitlines():
        if "Function properties for" in line:
            name = line.split("Function properties for")[1].strip()
        elif "Used" in line and "registers" in line and name:
            regs[name] = int(line.split("Used")[1].split("registers")[0])
            name = None
    return regs


# ---- GPU side ------------------------------------------------------------------------------------------
def _prepare_data(data_dir: Path) -> dict:
    """BVH, rays and reference hits of every scene and generation (the project's own code), cached
    as .npz on the device's disk for the ncu pass."""
    from traversal_programs.study import prepare

    data_dir.mkdir(parents=True, exist_ok=True)
    info = {}
    for s in SCENES:
        path = data_dir / f"{s}.npz"
        if not path.exists():
            t0 = time.time()
            w = prepare(s, WIDTH, HEIGHT, 1, 1)
            arrays = {"nodes": w.bvh.nodes, "tris": w.bvh.tri_woop, "tri_index": w.bvh.tri_index}
            for g in GENERATIONS:
                gen = w.rays(0, g)
                arrays[f"rays{g}"], arrays[f"ref_t{g}"], arrays[f"ref_tri{g}"] = gen.rays, gen.reference.t, gen.reference.tri
            np.savez(path, **arrays)
            print(f"prepared {s} in {time.time() - t0:.1f} s", flush=True)
        d = np.load(path)
        info[s] = {"nodes_bytes": int(d["nodes"].nbytes), "tris_bytes": int(d["tris"].nbytes),
                   "digest_bvh": digest(d["nodes"], d["tris"], d["tri_index"]),
                   **{f"digest_rays{g}": digest(d[f"rays{g}"], d[f"ref_t{g}"], d[f"ref_tri{g}"]) for g in GENERATIONS},
                   **{f"rays{g}": int(len(d[f"rays{g}"])) for g in GENERATIONS}}
    return info


def resident_blocks(regs_per_thread: int, threads_per_block: int) -> int:
    """Blocks one Hopper SM holds at once, as the occupancy calculator counts them: 64 K registers
    allocated per warp in units of 256, at most 64 warps and 32 blocks."""
    warps = -(-threads_per_block // 32)
    per_warp = max(256, -(-regs_per_thread * 32 // 256) * 256)
    return min(32, 64 // warps, 65536 // (per_warp * warps))


class GPU:
    """The cubin's kernels on CuPy, one scene's BVH uploaded at a time."""

    def __init__(self, cubin: Path):
        import cupy as cp

        self.cp = cp
        self.mod = cp.RawModule(path=str(cubin))
        props = cp.cuda.runtime.getDeviceProperties(0)
        self.props = props
        self.n_sm = props["multiProcessorCount"]
        self.fn = {}

    def f(self, name):
        if name not in self.fn:
            self.fn[name] = self.mod.get_function(name)
        return self.fn[name]

    def blocks_per_sm(self, name) -> int:
        """Resident 64-thread blocks per SM of a kernel (resident_blocks)."""
        return resident_blocks(self.f(name).num_regs, BLOCK)

    def upload_scene(self, d):
        cp = self.cp
        self.nodes = cp.asarray(d["nodes"].view(np.float32))
        self.tris = cp.asarray(d["tris"].astype(np.float32))
        self.tri_index = cp.asarray(d["tri_index"].astype(np.int32))

    # -- depth-first -----------------------------------------------------------------------------------
    def df_launch(self, kernel, rays, n, results, ray_counter, counters):
        grid = -(-n // BLOCK)
        if kernel.replace("_count", "") in PERSISTENT:
            grid = min(grid, self.n_sm * self.blocks_per_sm(kernel))
        self.f(kernel)((grid,), (BLOCK,), (rays, self.nodes, self.tris, self.tri_index, results, np.int32(n),
                                          ray_counter, counters))
        return grid

    # -- batch tracing -----------------------------------------------------------------------------------
    def spin(self, cycles: int) -> None:
        """One warp that spins for `cycles` SM cycles: launched ahead of a timed launch, it keeps the
        GPU busy while the host hands the timed kernel over, so the start event is recorded when the
        spin ends and the timed span holds no host launch latency (the queued timing)."""
        cp = self.cp
        if "spin" not in self.fn:
            self.fn["spin"] = cp.RawKernel(SPIN_SOURCE, "spin")
        self.fn["spin"]((1,), (32,), (np.int64(cycles),))

    def batch_run(self, variant, rays_np, rays, count: bool, timed: bool, spin_cycles: int = 0):
        """The host loop of traversal_programs.batch.trace_batch; returns (t, tri, info). spin_cycles:
        a spin kernel ahead of each launch that follows a host read (the collect and intersect
        launches), so their events time the GPU alone (queued timing)."""
        cp = self.cp
        n = len(rays_np)
        collect = BATCH[variant] + ("_count" if count else "")
        compact = self.f("batch_compact")
        intersect = self.f("batch_intersect" + ("_count" if count else ""))
        state = np.zeros((n, 4), np.int32)
        state[:, 2] = rays_np[:, 7].view(np.int32)
        state[:, 3] = -1
        d_state = cp.asarray(state)
        stacks = cp.empty((STACK_WORDS, n), cp.int32)
        stacks[0, :] = SENTINEL
        capacity = BATCH_BUFFER_PER_RAY * n
        cand = cp.empty(capacity, cp.int32)
        cand_count = cp.empty(n, cp.int32)
        lists = [cp.arange(n, dtype=cp.int32), cp.empty(n, cp.int32)]
        task_ray, task_slot = cp.empty(n, cp.int32), cp.empty(n, cp.int32)
        ctr = cp.zeros(3, cp.int32)
        counters = cp.zeros(4, cp.uint64)
        events = []
        n_active, limit, cur, passes = n, BATCH_FIRST_LIMIT, 0, 0
        cp.cuda.Device().synchronize()
        wall0 = time.perf_counter()
        while n_active > 0:
            share = capacity // n_active
            lim = max(1, min(limit, share))
            grid = -(-n_active // BLOCK)
            ctr.fill(0)
            cgrid = grid if variant == "batch" else min(grid, self.n_sm * self.blocks_per_sm(collect))
            ev = [cp.cuda.Event() for _ in range(5)] if timed else None
            if timed:
                if spin_cycles:
                    self.spin(spin_cycles)
                ev[0].record()
            self.f(collect)((cgrid,), (BLOCK,), (rays, self.nodes, d_state, stacks, np.int32(n), lists[cur],
                                                 np.int32(n_active), cand, np.int32(lim), np.int32(lim), cand_count,
                                                 ctr[2:], counters))
            if timed:
                ev[1].record()
            compact((grid,), (BLOCK,), (d_state, lists[cur], np.int32(n_active), cand_count, lists[1 - cur],
                                        task_ray, task_slot, ctr))
            if timed:
                ev[2].record()
            n_next, n_tasks = (int(x) for x in ctr[:2].get())
            if timed:  # after the host read, so that its latency is not counted as kernel time
                if spin_cycles and n_tasks:
                    self.spin(spin_cycles)
                ev[3].record()
            if n_tasks:
                intersect((-(-n_tasks // BLOCK),), (BLOCK,), (rays, self.tris, d_state, task_ray, task_slot,
                                                              np.int32(n_tasks), cand, np.int32(lim), cand_count,
                                                              counters))
            if timed:
                ev[4].record()
                events.append((ev, n_tasks > 0))
            passes += 1
            n_active, cur, limit = n_next, 1 - cur, limit * 2
            if passes > 10_000:
                raise RuntimeError("batch tracing did not finish")
        cp.cuda.Device().synchronize()
        wall = time.perf_counter() - wall0
        final = d_state.get()
        row = final[:, 3]
        t = final[:, 2].view(np.float32).copy()
        tri = np.where(row >= 0, self.tri_index.get()[np.maximum(row, 0)], -1).astype(np.int32)
        info = {"passes": passes, "wall_ms": wall * 1e3, "counters": counters.get().tolist()}
        if timed:
            ms = {"collect": 0.0, "compact": 0.0, "intersect": 0.0}
            for ev, has in events:
                ms["collect"] += cp.cuda.get_elapsed_time(ev[0], ev[1])
                ms["compact"] += cp.cuda.get_elapsed_time(ev[1], ev[2])
                if has:
                    ms["intersect"] += cp.cuda.get_elapsed_time(ev[3], ev[4])
            info["kernel_ms_by_phase"] = ms
            info["kernel_ms"] = sum(ms.values())
        return t, tri, info


def hit_check(t, tri, ref_t, ref_tri) -> dict:
    """The same check as traversal_programs.study.check_hits: same triangle, same t bits for hits."""
    same_tri = tri == ref_tri
    hit = ref_tri >= 0
    same_t = ~hit | (t.view(np.uint32) == ref_t.view(np.uint32))
    return {"same_triangle_fraction": float(same_tri.mean()), "same_t_fraction": float(same_t.mean()),
            "validated": bool(same_tri.all() and same_t.all())}


def counter_metrics(c) -> dict:
    c = [int(x) for x in c]
    return {"steps": c[0], "tests": c[2], "step_efficiency": c[1] / (32 * c[0]) if c[0] else 0.0,
            "test_efficiency": c[3] / (32 * c[2]) if c[2] else 0.0}


def microbench(gpu) -> dict:
    """Achievable bandwidths: L2 (a buffer that fits, read repeatedly with ld.global.cg), DRAM read
    (1 GiB) and copy (512 MiB -> 512 MiB, bytes read + written)."""
    cp = gpu.cp
    sink = cp.zeros(1, cp.uint32)
    grid = gpu.n_sm * 8
    out = {}

    def timed(fn, args, reps=5):
        fn((grid,), (512,), args)
        cp.cuda.Device().synchronize()
        ts = []
        for _ in range(reps):
            a, b = cp.cuda.Event(), cp.cuda.Event()
            a.record()
            fn((grid,), (512,), args)
            b.record()
            b.synchronize()
            ts.append(cp.cuda.get_elapsed_time(a, b))
        return float(np.median(ts)) / 1e3

    rd = gpu.f("stream_read_cg")
    for mb in (8, 16, 32):
        buf = cp.full(mb * 2**20 // 4, 7, cp.uint32)
        reps = 50
        s = timed(rd, (buf, np.uint64(buf.size // 4), np.int32(reps), sink))
        out[f"l2_read_gbps_{mb}mb"] = buf.nbytes * reps / s / 1e9
        del buf
    big = cp.full(2**28, 3, cp.uint32)
    s = timed(rd, (big, np.uint64(big.size // 4), np.int32(1), sink))
    out["dram_read_gbps"] = big.nbytes / s / 1e9
    half = big.size // 2
    a, b = big[:half], big[half:]
    s = timed(gpu.f("stream_copy"), (a, b, np.uint64(half // 4)))
    out["dram_copy_gbps"] = 2 * a.nbytes / s / 1e9
    return out


ISSUE_KERNELS = {"issue_ffma": 1, "issue_fmin": 1, "issue_imad": 1, "issue_iadd": 1, "issue_lop": 1,
                 "issue_fsetp_sel": 2, "issue_ffma_fmin": 2}  # kernel -> instructions per asm statement


def microbench_sm(gpu, iters: int = 4096) -> dict:
    """Per-SM throughputs at 64 resident warps (8 blocks of 256 per SM, one wave), in warp
    instructions (or L1 requests / sectors) per SM cycle from each block's clock64 span."""
    cp = gpu.cp
    blocks = gpu.n_sm * 8
    spans = cp.zeros(blocks, cp.int64)
    sink = cp.zeros(1, cp.uint32)
    out = {}
    for name, per in ISSUE_KERNELS.items():
        fn = gpu.f(name)
        for _ in range(2):  # the second launch is the measured one
            fn((blocks,), (256,), (np.int32(iters), spans, sink))
        cp.cuda.Device().synchronize()
        sp = spans.get()
        # per block (median) and over the whole wave (the longest block): warps of an SM run together
        out[f"{name}_warp_insts_per_sm_cycle"] = 64 * 8 * per * iters / float(np.median(sp))
        out[f"{name}_warp_insts_per_sm_cycle_longest_block"] = 64 * 8 * per * iters / float(sp.max())
    table = cp.asarray(np.random.default_rng(0).random((2048, 4), dtype=np.float32))  # 32 KB: fits L1
    for spread, sectors in ((1, 16), (8, 32)):
        fn = gpu.f("l1_gather")
        for _ in range(2):
            fn((blocks,), (256,), (table, np.int32(2047), np.int32(spread), np.int32(iters // 4), spans, sink))
        cp.cuda.Device().synchronize()
        sp = spans.get()
        span = float(np.median(sp))
        req = 64 * 4 * (iters // 4) / span
        out[f"l1_gather_spread{spread}_requests_per_sm_cycle_longest_block"] = 64 * 4 * (iters // 4) / float(sp.max())
        out[f"l1_gather_spread{spread}_requests_per_sm_cycle"] = req
        out[f"l1_gather_spread{spread}_sectors_per_sm_cycle"] = req * sectors
    return out


def _launch_inputs(gpu, data_dir: Path):
    """Per scene (its BVH uploaded) and generation: (scene, generation, rays as numpy, reference t and
    triangle, and on the device the rays, a results buffer, the ray counter and the SIMT counters);
    the device buffers are made per generation."""
    import cupy as cp

    for s in SCENES:
        d = np.load(data_dir / f"{s}.npz")
        gpu.upload_scene(d)
        for g in GENERATIONS:
            rays_np = d[f"rays{g}"].astype(np.float32)
            rays = cp.asarray(rays_np)
            results = cp.empty((len(rays_np), 2), cp.int32)
            yield (s, g, rays_np, d[f"ref_t{g}"], d[f"ref_tri{g}"], rays, results, cp.zeros(1, cp.int32),
                   cp.zeros(4, cp.uint64))
            del rays, results


def measure(data_dir: str, out_path: str, cubin: str) -> None:
    import cupy as cp

    data_dir = Path(data_dir)
    gpu = GPU(Path(cubin))
    p = gpu.props
    res = {"device": p["name"].decode(), "sm_count": gpu.n_sm, "clock_mhz": p["clockRate"] / 1000,
           "memory_clock_mhz": p["memoryClockRate"] / 1000, "l2_bytes": p["l2CacheSize"],
           "cupy": cp.__version__, "cuda_runtime": cp.cuda.runtime.runtimeGetVersion(),
           "driver": cp.cuda.runtime.driverGetVersion(), "width": WIDTH, "height": HEIGHT, "block": BLOCK,
           "timed_launches": TIMED_LAUNCHES, "batch_repeats": BATCH_REPEATS,
           "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"), "configs": {}, "errors": {}}
    res["microbench"] = {}
    for bench in (microbench, microbench_sm):  # first: seconds, and independent of the rest
        try:
            res["microbench"] |= bench(gpu)
        except Exception as e:
            res["errors"][bench.__name__] = repr(e)
    print(json.dumps(res["microbench"], indent=1), flush=True)
    write_json_atomic(out_path, res)
    res["scenes"] = _prepare_data(data_dir)
    local = Path("local_digests.json")
    if local.exists():
        res["digests_equal_packing_machine"] = {}
        for sc, dg in json.loads(local.read_text()).items():
            same = all(res["scenes"][sc][k] == v for k, v in dg.items())
            res["digests_equal_packing_machine"][sc] = same
            if not same and os.environ.get("OUT"):  # the simulator's rays (16-SM subset), BVH and reference
                d = np.load(data_dir / f"{sc}.npz")
                extra = {}
                for g in GENERATIONS:
                    idx = ray_subset(len(d[f"rays{g}"]), 16, gpu.n_sm)
                    extra |= {f"idx{g}": idx, f"rays{g}": d[f"rays{g}"][idx], f"ref_t{g}": d[f"ref_t{g}"][idx],
                              f"ref_tri{g}": d[f"ref_tri{g}"][idx]}
                np.savez_compressed(Path(os.environ["OUT"]) / f"device_{sc}.npz", nodes=d["nodes"], tris=d["tris"],
                                    tri_index=d["tri_index"], **extra)
    names = [k for k in DF_KERNELS] + list(BATCH.values()) + ["batch_compact", "batch_intersect"]
    res["registers"] = {n: gpu.f(n).num_regs for n in names}
    res["local_bytes"] = {n: gpu.f(n).local_size_bytes for n in names}
    res["blocks_per_sm"] = {n: gpu.blocks_per_sm(n) for n in names}
    write_json_atomic(out_path, res)
    for s, g, rays_np, ref_t, ref_tri, rays, results, ray_counter, counters in _launch_inputs(gpu, data_dir):
        n = len(rays_np)
        for k in DF_KERNELS + tuple(BATCH):
            t0 = time.time()
            try:
                rec = {"rays": n}
                if k in BATCH:
                    t, tri, info = gpu.batch_run(k, rays_np, rays, count=True, timed=False)
                    rec["count_run"] = hit_check(t, tri, ref_t, ref_tri) | counter_metrics(info["counters"])
                    rec["passes"] = info["passes"]
                    runs = []
                    for _ in range(BATCH_REPEATS):
                        t, tri, info = gpu.batch_run(k, rays_np, rays, count=False, timed=True)
                        runs.append(info)
                    rec |= hit_check(t, tri, ref_t, ref_tri)
                    ms = [r["kernel_ms"] for r in runs]
                    rec["kernel_ms_all"] = ms
                    rec["kernel_ms"] = float(np.median(ms))
                    rec["wall_ms"] = float(np.median([r["wall_ms"] for r in runs]))
                    i = int(np.argsort(ms)[len(ms) // 2])
                    rec["kernel_ms_by_phase"] = runs[i]["kernel_ms_by_phase"]
                else:
                    ray_counter.fill(0)
                    counters.fill(0)
                    results.fill(-7)
                    gpu.df_launch(k + "_count", rays, n, results, ray_counter, counters)
                    cp.cuda.Device().synchronize()
                    r = results.get()
                    rec["count_run"] = hit_check(r[:, 0].view(np.float32), r[:, 1], ref_t, ref_tri) \
                        | counter_metrics(counters.get())
                    results.fill(-7)
                    times = []
                    for _ in range(TIMED_LAUNCHES + 1):
                        ray_counter.fill(0)
                        a, b = cp.cuda.Event(), cp.cuda.Event()
                        a.record()
                        grid = gpu.df_launch(k, rays, n, results, ray_counter, counters)
                        b.record()
                        b.synchronize()
                        times.append(cp.cuda.get_elapsed_time(a, b))
                    r = results.get()
                    rec |= hit_check(r[:, 0].view(np.float32), r[:, 1], ref_t, ref_tri)
                    rec["grid"] = grid
                    rec["kernel_ms_all"] = times[1:]  # the first launch warms the L2
                    rec["kernel_ms"] = float(np.median(times[1:]))
                rec["mrays_per_s"] = n / (rec["kernel_ms"] / 1e3) / 1e6
                res["configs"][key(s, g, k)] = rec
                print(f"{key(s, g, k):32s} {rec['mrays_per_s']:9.1f} Mrays/s  valid {rec['validated']}"
                      f"/{rec['count_run']['validated']}  T {rec['count_run']['step_efficiency']:.4f} "
                      f"I {rec['count_run']['test_efficiency']:.4f}  ({time.time() - t0:.1f} s)", flush=True)
            except Exception as e:  # recorded, the sweep goes on
                res["errors"][key(s, g, k)] = repr(e)
                print(f"{key(s, g, k)}: ERROR {e!r}", flush=True)
            write_json_atomic(out_path, res)
    write_json_atomic(out_path, res)


def measure_queued(data_dir: str, out_path: str, cubin: str, kernels=None) -> None:
    """Every configuration timed twice in one session: as `measure` does (isolated: the start event on
    an idle GPU, so the span includes the host's launch latency) and queued (a spin kernel ahead of the
    launch, SPIN_CYCLES), with the hits checked; and the spin kernel alone both ways (the launch
    latency the isolated span adds)."""
    import cupy as cp

    data_dir = Path(data_dir)
    gpu = GPU(Path(cubin))
    p = gpu.props
    res = {"device": p["name"].decode(), "sm_count": gpu.n_sm, "clock_mhz": p["clockRate"] / 1000,
           "cupy": cp.__version__, "width": WIDTH, "height": HEIGHT, "block": BLOCK,
           "timed_launches": TIMED_LAUNCHES, "batch_repeats": BATCH_REPEATS, "spin_cycles": SPIN_CYCLES,
           "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"), "configs": {}, "errors": {}}

    def timed(launch, before, queued: bool) -> float:
        before()
        if queued:
            gpu.spin(SPIN_CYCLES)
        a, b = cp.cuda.Event(), cp.cuda.Event()
        a.record()
        launch()
        b.record()
        b.synchronize()
        return cp.cuda.get_elapsed_time(a, b)

    # the launch latency alone: a 10 us spin (19,800 cycles), isolated and queued
    probe = {}
    for mode in ("isolated", "queued"):
        ms = [timed(lambda: gpu.spin(19_800), lambda: None, mode == "queued") for _ in range(TIMED_LAUNCHES + 1)]
        probe[mode] = float(np.median(ms[1:]))
    res["spin_10us_ms"] = probe
    print("spin 10 us:", probe, flush=True)
    res["scenes"] = _prepare_data(data_dir)
    write_json_atomic(out_path, res)
    for s, g, rays_np, ref_t, ref_tri, rays, results, ray_counter, counters in _launch_inputs(gpu, data_dir):
        n = len(rays_np)
        for k in DF_KERNELS + tuple(BATCH):
            if kernels and k not in kernels:
                continue
            t0 = time.time()
            try:
                rec = {"rays": n}
                if k in BATCH:
                    for mode, spin in (("isolated", 0), ("queued", SPIN_CYCLES)):
                        runs = []
                        for _ in range(BATCH_REPEATS):
                            t, tri, info = gpu.batch_run(k, rays_np, rays, count=False, timed=True,
                                                         spin_cycles=spin)
                            runs.append(info)
                        check = hit_check(t, tri, ref_t, ref_tri)
                        ms = [r["kernel_ms"] for r in runs]
                        i = int(np.argsort(ms)[len(ms) // 2])
                        rec[mode] = {"kernel_ms": float(np.median(ms)), "kernel_ms_all": ms,
                                     "kernel_ms_by_phase": runs[i]["kernel_ms_by_phase"],
                                     "passes": info["passes"], "validated": check["validated"]}
                else:
                    def launch():
                        gpu.df_launch(k, rays, n, results, ray_counter, counters)

                    for mode in ("isolated", "queued"):
                        results.fill(-7)
                        ms = [timed(launch, lambda: ray_counter.fill(0), mode == "queued")
                              for _ in range(TIMED_LAUNCHES + 1)]
                        r = results.get()
                        check = hit_check(r[:, 0].view(np.float32), r[:, 1], ref_t, ref_tri)
                        rec[mode] = {"kernel_ms": float(np.median(ms[1:])), "kernel_ms_all": ms[1:],
                                     "validated": check["validated"]}
                rec["validated"] = rec["isolated"]["validated"] and rec["queued"]["validated"]
                for mode in ("isolated", "queued"):
                    rec[mode]["mrays_per_s"] = n / (rec[mode]["kernel_ms"] / 1e3) / 1e6
                res["configs"][key(s, g, k)] = rec
                print(f"{key(s, g, k):32s} isolated {rec['isolated']['mrays_per_s']:8.1f}  queued "
                      f"{rec['queued']['mrays_per_s']:8.1f} Mrays/s  valid {rec['validated']} "
                      f"({time.time() - t0:.1f} s)", flush=True)
            except Exception as e:  # recorded, the sweep goes on
                res["errors"][key(s, g, k)] = repr(e)
                print(f"{key(s, g, k)}: ERROR {e!r}", flush=True)
            write_json_atomic(out_path, res)
    write_json_atomic(out_path, res)


def ncu_pass(data_dir: str, part: str, scene: str, gen: int, manifest: str, cubin: str) -> None:
    """Run one scene and generation's kernels once each, under ncu. Before each configuration the
    `_count` variant of the kernel (depth-first) or while_while_count (batch) runs unprofiled
    (ncu's kernel filter names the timed kernels only), so that ncu, with --cache-control none,
    sees the warm L2 that the timed launches see."""
    import cupy as cp

    gpu = GPU(Path(cubin))
    d = np.load(Path(data_dir) / f"{scene}.npz")
    gpu.upload_scene(d)
    rays_np = d[f"rays{gen}"].astype(np.float32)
    n = len(rays_np)
    rays = cp.asarray(rays_np)
    results = cp.empty((n, 2), cp.int32)
    ray_counter = cp.zeros(1, cp.int32)
    counters = cp.zeros(4, cp.uint64)
    launches = []
    for k in (DF_KERNELS if part == "df" else ("batch",)):
        ray_counter.fill(0)
        gpu.df_launch((k if part == "df" else "while_while") + "_count", rays, n, results, ray_counter, counters)
        if k in BATCH:
            _, _, info = gpu.batch_run(k, rays_np, rays, count=False, timed=False)
            launches.append({"config": key(scene, gen, k), "passes": info["passes"]})
        else:
            ray_counter.fill(0)
            gpu.df_launch(k, rays, n, results, ray_counter, counters)
            launches.append({"config": key(scene, gen, k), "kernel": k})
        cp.cuda.Device().synchronize()
    write_json_atomic(manifest, launches)


def ncu_metric_list(query_file: str, part: str) -> str:
    """The metrics of NCU_METRICS (batch: without the stall counters, fewer replay passes) whose base
    name `ncu --query-metrics` lists on this device."""
    known = set()
    for line in Path(query_file).read_text().splitlines():
        tok = line.split()
        if tok and "__" in tok[0]:
            known.add(tok[0])
    want = [m for m in NCU_METRICS if part == "df" or "issue_stalled" not in m]
    if len(known) < 200:  # not the listing expected: keep them all (ncu names the bad one if any)
        return ",".join(want)
    return ",".join(m for m in want if m.split(".")[0] in known or m.startswith("launch__"))


def ncu_kernel_regex(part: str) -> str:
    if part == "df":
        return "regex:^(" + "|".join(DF_KERNELS) + ")$"
    return "regex:^(batch_collect|batch_compact|batch_intersect)$"


def ncu_parse(csv_path: str, manifest_path: str, out_path: str) -> None:
    """ncu --csv --page raw rows -> per-configuration sums (and, for batch, sums over its launches)."""
    import csv

    rows = list(csv.reader(open(csv_path)))
    start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
    header, data = rows[start], [r for r in rows[start + 2:] if len(r) == len(rows[start])]
    col = {h: i for i, h in enumerate(header)}
    name_col = col.get("Kernel Name")

    def num(r, m):
        v = r[col[m]].replace(",", "") if m in col else ""
        try:
            return float(v)
        except ValueError:
            return float("nan")

    metrics = [m for m in NCU_METRICS if m in col]
    manifest = json.loads(Path(manifest_path).read_text())
    out = json.loads(Path(out_path).read_text()) if Path(out_path).exists() else {}
    pos = 0
    for entry in manifest:
        if "kernel" in entry:
            rs = [data[pos]]
            assert rs[0][name_col].startswith(entry["kernel"]), (rs[0][name_col], entry)
            pos += 1
        else:
            rs = []
            while pos < len(data) and data[pos][name_col].startswith("batch_"):
                rs.append(data[pos])
                pos += 1
                # the next configuration starts with another leaf collection after this one's last pass
                n_collect = sum(r[name_col].startswith("batch_collect") for r in rs)
                if n_collect == entry["passes"] and (pos >= len(data) or data[pos][name_col].startswith("batch_collect")):
                    break
        agg = {}
        for m in metrics:
            vals = [num(r, m) for r in rs]
            if m.endswith(".sum") or m == "gpu__time_duration.sum":
                agg[m] = float(np.nansum(vals))
            else:  # percentages, per-launch values: time-weighted mean
                w = [num(r, "gpu__time_duration.sum") for r in rs]
                agg[m] = float(np.average(vals, weights=w)) if sum(w) else float("nan")
        agg["launches"] = len(rs)
        out[entry["config"]] = agg
    out["_missing_metrics"] = [m for m in NCU_METRICS if m not in col]
    write_json_atomic(out_path, out)
    print(f"parsed {len(manifest)} configurations, {pos} of {len(data)} rows")


def ncu_derived(m: dict) -> dict:
    """The comparison metrics from summed ncu counters (the simulator's names)."""
    def ratio(a, b):
        return a / b if b else float("nan")

    def s(name):
        return m.get(name, float("nan"))
    lsu = {f"{sp}_{op}": (s(f"l1tex__t_sectors_pipe_lsu_mem_{sp}_op_{op}.sum"),
                          s(f"l1tex__t_requests_pipe_lsu_mem_{sp}_op_{op}.sum"))
           for sp, op in (("global", "ld"), ("global", "st"), ("global", "atom"), ("global", "red"), ("local", "ld"),
                          ("local", "st"))}
    all_sec = sum(v[0] for v in lsu.values() if not math.isnan(v[0]))
    all_req = sum(v[1] for v in lsu.values() if not math.isnan(v[1]))
    stalls = {r: s(f"smsp__warps_issue_stalled_{r}.sum") for r in STALL_REASONS}
    total = sum(v for v in stalls.values() if not math.isnan(v))
    groups = {g: sum(stalls.get(r, 0.0) for r in rs if not math.isnan(stalls.get(r, float("nan")))) / total
              if total else float("nan") for g, rs in STALL_GROUPS.items()}
    top = sorted(((v / total, r) for r, v in stalls.items() if total and not math.isnan(v)), reverse=True)[:3]
    l2 = s("lts__t_sectors_lookup_hit.sum"), s("lts__t_sectors_lookup_miss.sum")
    l1 = s("l1tex__t_sectors_lookup_hit.sum"), s("l1tex__t_sectors_lookup_miss.sum")
    dur = s("gpu__time_duration.sum") * 1e-9
    return {
        "warp_execution_efficiency": ratio(s("smsp__thread_inst_executed.sum"), 32 * s("smsp__inst_executed.sum")),
        "issue_slot_utilization": ratio(s("smsp__issue_active.sum"), s("smsp__cycles_active.sum")),
        "achieved_occupancy": ratio(s("smsp__warps_active.sum"), 16 * s("smsp__cycles_active.sum")),
        "l1_hit_rate": ratio(l1[0], l1[0] + l1[1]), "l2_hit_rate": ratio(l2[0], l2[0] + l2[1]),
        "global_load_sectors_per_request": ratio(*lsu["global_ld"]),
        "local_load_sectors_per_request": ratio(*lsu["local_ld"]),
        "sectors_per_request": ratio(all_sec, all_req),
        "dram_bytes": s("dram__bytes_read.sum") + s("dram__bytes_write.sum"),
        "dram_gbps": ratio(s("dram__bytes_read.sum") + s("dram__bytes_write.sum"), dur) / 1e9,
        "dram_throughput_pct": s("dram__throughput.avg.pct_of_peak_sustained_elapsed"),
        "sm_throughput_pct": s("sm__throughput.avg.pct_of_peak_sustained_elapsed"),
        "memory_throughput_pct": s("gpu__compute_memory_throughput.avg.pct_of_peak_sustained_elapsed"),
        "warp_insts": s("smsp__inst_executed.sum"),
        "stall_groups": groups, "top_stalls": [[r, f] for f, r in top],
        "ncu_ms": dur * 1e3,
    }


def adopt_depth_first(committed_measured: str, committed_ncu: str, new_measured: str, new_ncu: str, note: str) -> None:
    """Take a new device run's depth-first rows (speed, counters, ncu) into the committed files; batch
    tracing keeps its rows and their ncu profile. The new run's top-level facts (date, registers,
    blocks per SM, digests, microbenchmarks) become the file's; the replaced depth-first speeds stay
    in `depth_first_replaced` with their date and `note` (why they were measured again)."""
    old, new = json.loads(Path(committed_measured).read_text()), json.loads(Path(new_measured).read_text())
    if new.get("errors"):
        raise SystemExit(f"the new run has errors: {new['errors']}")
    df = [k for k in new["configs"] if k.split("/")[2] in DF_KERNELS]
    if not df or not all(new["configs"][k]["validated"] and new["configs"][k]["count_run"]["validated"] for k in df):
        raise SystemExit("the new run's depth-first rows are missing or not validated")
    out = {k: v for k, v in new.items() if k != "configs"}
    out["configs"] = {k: (new["configs"][k] if k in df else v) for k, v in old["configs"].items()}
    out["depth_first_replaced"] = {
        "measured_at": old["measured_at"], "note": note,
        "registers": {k: old["registers"][k] for k in DF_KERNELS}, "blocks_per_sm": {k: old["blocks_per_sm"][k] for k in DF_KERNELS},
        "mrays_per_s": {k: old["configs"][k]["mrays_per_s"] for k in df}}
    if "batch_measurement" in old:
        bm = {k: v for k, v in old["batch_measurement"].items() if k != "depth_first_remeasured_mrays_per_s"}
        bm["note"] = "the 24 batch-tracing rows come from this run (and its ncu profile); the depth-first rows from measured_at"
        out["batch_measurement"] = bm
    write_json_atomic(committed_measured, out)
    ncu_old, ncu_new = json.loads(Path(committed_ncu).read_text()), json.loads(Path(new_ncu).read_text())
    missing = [k for k in df if k not in ncu_new]
    if missing:
        raise SystemExit(f"the new ncu file lacks {missing[:3]}...")
    merged = {k: (ncu_new[k] if k in df else v) for k, v in ncu_old.items()}
    merged["_missing_metrics"] = sorted(set(ncu_old.get("_missing_metrics", [])) | set(ncu_new.get("_missing_metrics", [])))
    write_json_atomic(committed_ncu, merged)
    print(f"adopted {len(df)} depth-first rows measured at {new['measured_at']}")


# ---- CPU: the simulator on the same BVH and rays ----------------------------------------------------------
def scaled_preset(name: str, n_sm: int, blocks_per_sm: int, prog_regs: int):
    """The preset with n_sm of its SMs and the same share of L2 and DRAM bandwidth (per-SM load
    and per-SM bandwidth as on the whole card; L2 capacity whole: the BVH is shared by all SMs),
    its register file sized so that the simulated kernel gets the real binary's blocks per SM."""
    from simt_sim.config import preset

    cfg = preset(name)
    f = n_sm / cfg.n_sm
    per_warp = -(-prog_regs * 32 // cfg.register_alloc_unit) * cfg.register_alloc_unit
    return cfg.with_(n_sm=n_sm, l2_bank_bytes_per_cycle=cfg.l2_bank_bytes_per_cycle * f,
                     dram_bytes_per_cycle=cfg.dram_bytes_per_cycle * f,
                     registers_per_sm=max(cfg.registers_per_sm // 4, blocks_per_sm * (BLOCK // 32) * per_warp))


def ray_subset(n: int, n_sm: int, full_sms: int) -> np.ndarray:
    """Rays of the 64-ray blocks b with b mod full_sms < n_sm: the blocks that n_sm of the card's
    SMs receive in the first rounds of dispatch, so each simulated SM sees the same stream of
    neighbouring blocks as a real one (and the same number of waves)."""
    b = np.arange(-(-n // BLOCK))
    sel = b[(b % full_sms) < n_sm]
    idx = (sel[:, None] * BLOCK + np.arange(BLOCK)).ravel()
    return idx[idx < n]


def _relabel_memory(prog):
    """A copy of `prog` whose memory instructions carry a region per space and kind (so that the
    per-region counters give sectors per request of global loads alone); the original region of
    every pc stays available for the T / I efficiencies through per_pc."""
    from simt_sim import isa
    from simt_sim.program import Program

    regions = list(prog.regions)
    code = prog.code.copy()
    for pc, ins in enumerate(prog.instructions()):
        op = ins.op
        for prefix, label in (("ld.global", "mem_ld_global"), ("ld.ro", "mem_ld_ro"), ("ld.local", "mem_ld_local"),
                              ("st.local", "mem_st_local"), ("st.global", "mem_st_global"), ("atom.global", "mem_atom")):
            if op.startswith(prefix):
                if label not in regions:
                    regions.append(label)
                code[pc, isa.F_REGION] = regions.index(label)
    return Program(name=prog.name, code=code, n_regs=prog.n_regs, n_preds=prog.n_preds, regions=regions,
                   local_bytes=prog.local_bytes, shared_bytes=prog.shared_bytes, params=list(prog.params))


def _warm_l2_program():
    from simt_sim.builder import KernelBuilder

    b = KernelBuilder("warm_l2")
    i = b.global_thread_id()
    with b.scope():
        b.exit(guard=b.isetp("ge", i, b.param("n")))
    b.ld("global", b.imad(i, 16, b.param("src")), width=4)
    return b.build()


def _warm_l2(dev, addr: int, n_bytes: int):
    """Read a buffer once through L2 (16 B per thread): the timed launches on the GPU run after a
    launch of the same kernel, so BVH and rays are L2-resident there."""
    n = n_bytes // 16
    if n:
        dev.launch(_warm_l2_program(), -(-n // 256), 256, {"src": addr, "n": n})


def warm_device(cfg):
    """A Device whose uploads pass once through L2 (a streaming read), as on the GPU, where the timed
    launch follows an identical one that left BVH, rays and ray state L2-resident (arrays over 32 MB,
    the batch stacks, are left cold)."""
    from simt_sim.device import Device

    class WarmDevice(Device):
        def upload(self, array):
            addr = super().upload(array)
            if np.asarray(array).nbytes <= 32 << 20:
                _warm_l2(self, addr, np.asarray(array).nbytes)
            return addr
    return WarmDevice(cfg)


def _pcs(prog):
    ins = prog.instructions()
    step = next((pc for pc, i in enumerate(ins) if i.op == "ld.ro.v4" and prog.regions[i.region] == "traversal"
                 and i.imm == 0), None)
    test = next((pc for pc, i in enumerate(ins) if i.op == "ffma" and prog.regions[i.region] == "intersection"), None)
    return step, test


def sim_metrics(stats_list, progs, orig_progs, n_rays_scaled) -> dict:
    """The comparison metrics of a list of launches (one kernel, or a batch loop)."""
    def tot(c):
        return sum(s.total(c) for s in stats_list)

    def mem(c):
        return sum(s.memory[c] for s in stats_list)

    def reg(region, c):
        return sum(s.region_total(region, c) for s in stats_list)
    cycles = sum(s.cycles for s in stats_list)
    time_s = sum(s.time_s for s in stats_list)
    wi, ti = tot("warp_insts"), tot("thread_insts")
    sched = {}
    warp = {}
    for s in stats_list:
        for k, v in s.scheduler_states.items():
            sched[k] = sched.get(k, 0) + v
        for r in s.warp_states.values():
            for k, v in r.items():
                warp[k] = warp.get(k, 0) + v
    wtot = sum(warp.values())
    groups = {g: sum(warp.get(x, 0) for x in xs) / wtot if wtot else 0.0 for g, xs in SIM_STATE_GROUPS.items()}
    top = sorted(((v / wtot, k) for k, v in warp.items() if wtot), reverse=True)[:3]
    # step / test efficiency and T / I from per_pc with the original regions
    step_w = step_t = test_w = test_t = 0
    reg_w, reg_t = {}, {}
    for s, p, op in zip(stats_list, progs, orig_progs):
        w, t = s.per_pc["warp_insts"], s.per_pc["thread_insts"]
        ps, pt = _pcs(op)
        if ps is not None:
            step_w, step_t = step_w + int(w[ps]), step_t + int(t[ps])
        if pt is not None:
            test_w, test_t = test_w + int(w[pt]), test_t + int(t[pt])
        codes = op.code[:, 10]
        for ri, rname in enumerate(op.regions):
            mask = codes == ri
            reg_w[rname] = reg_w.get(rname, 0) + int(w[mask].sum())
            reg_t[rname] = reg_t.get(rname, 0) + int(t[mask].sum())
    l1a, l1h = mem("l1_accesses") + mem("ro_accesses"), mem("l1_hits") + mem("ro_hits")
    g_sec = reg("mem_ld_global", "mem_sectors") + reg("mem_ld_ro", "mem_sectors")
    g_req = reg("mem_ld_global", "mem_requests") + reg("mem_ld_ro", "mem_requests")
    l_sec, l_req = reg("mem_ld_local", "mem_sectors"), reg("mem_ld_local", "mem_requests")
    cfg = stats_list[0].config
    peak = cfg["dram_bytes_per_cycle"] * cfg["dram_mhz"] * 1e6
    dram = mem("dram_read_bytes") + mem("dram_write_bytes")
    slots = sum(sched.values())
    return {
        "cycles": cycles, "time_s": time_s, "mrays_per_s": n_rays_scaled / time_s / 1e6,
        "warp_insts": wi, "warp_execution_efficiency": ti / (32 * wi) if wi else 0.0,
        "step_efficiency": step_t / (32 * step_w) if step_w else 0.0, "steps": step_w,
        "test_efficiency": test_t / (32 * test_w) if test_w else 0.0, "tests": test_w,
        "simt_efficiency": {r: reg_t[r] / (32 * reg_w[r]) for r in reg_w if reg_w[r]},
        # per scheduler cycle with a resident warp, as ncu's smsp__issue_active / smsp__cycles_active
        "issue_slot_utilization": sched.get("issued", 0) / (slots - sched.get("idle", 0)) if slots else 0.0,
        "issue_slot_utilization_elapsed": sched.get("issued", 0) / slots if slots else 0.0,
        "active_fraction": 1 - sched.get("idle", 0) / slots if slots else 0.0,
        "scheduler_states": sched, "warp_states": warp,
        "achieved_occupancy": sum(s.engine.get("resident_warp_cycles", 0) for s in stats_list)
        / sum(s.cycles * cfg["n_sm"] * cfg["max_warps_per_sm"] for s in stats_list),
        # per scheduler cycle with a resident warp, as ncu's smsp__warps_active / (16 x smsp__cycles_active)
        "achieved_occupancy_active": sum(s.engine.get("resident_warp_cycles", 0) for s in stats_list)
        / ((slots - sched.get("idle", 0)) * cfg["max_warps_per_sm"] / cfg["n_schedulers"])
        if slots > sched.get("idle", 0) else 0.0,
        "l1_hit_rate": l1h / l1a if l1a else 0.0, "l2_hit_rate": mem("l2_hits") / mem("l2_accesses") if mem("l2_accesses") else 0.0,
        "global_load_sectors_per_request": g_sec / g_req if g_req else 0.0,
        "local_load_sectors_per_request": l_sec / l_req if l_req else 0.0,
        "sectors_per_request": tot("mem_sectors") / tot("mem_requests") if tot("mem_requests") else 0.0,
        "dram_bytes": dram, "dram_utilization": dram / time_s / peak if time_s else 0.0,
        "l2_busy": mem("l2_busy_cycles") / (cycles * cfg["l2_banks"]) if cycles else 0.0,
        "dram_busy": mem("dram_busy_cycles") / (cycles * cfg["dram_channels"]) if cycles else 0.0,
        # the L1's busier stage (tag, or data where it is a stage of its own), as ncu's L1TEX throughput
        "l1_tag_busy": max(mem("l1_stage_busy_cycles"), mem("l1_data_busy_cycles") if cfg.get("l1_data_stage_pipelined")
                           else 0.0) / (cycles * cfg["n_sm"]) if cycles else 0.0,
        "l1_tag_wait_cycles": mem("l1_tag_wait_cycles"),
        # the L1's work as counted (ncu: l1tex__data_pipe_lsu_wavefronts; the tag lines; the stage's cycles)
        "l1_data_wavefronts": int(mem("l1_data_wavefronts")), "l1_tag_lookups": int(mem("l1_tag_lookups")),
        "l1_stage_busy_cycles": mem("l1_stage_busy_cycles"),
        "stall_groups": groups, "top_stalls": [[k, f] for f, k in top],
        "wall_s": sum(s.engine.get("wall_s", 0.0) for s in stats_list),
    }


def simulate_one(args) -> tuple:
    """One configuration on the scaled preset with `overrides` (preset fields); returns (key, record)."""
    scene, gen, kernel, n_sm, measured_path, overrides = args
    from traversal_programs import batch as BT
    from traversal_programs import depth_first as DF
    from traversal_programs.study import check_hits, prepare

    meas = json.loads(Path(measured_path).read_text())
    gpu_name = "H200" if "H200" in meas["device"] else "H100"
    full_sms = meas["sm_count"]
    work = prepare(scene, WIDTH, HEIGHT, 1, 1)
    gen_rays = work.rays(0, gen)
    dg = digest(gen_rays.rays, gen_rays.reference.t, gen_rays.reference.tri)
    if dg != meas["scenes"][scene][f"digest_rays{gen}"]:
        raise RuntimeError(f"{scene} generation {gen}: rays differ from the device's ({dg})")
    idx = ray_subset(gen_rays.n_rays, n_sm, full_sms)
    rays = gen_rays.rays[idx]
    t0 = time.time()
    if kernel in BATCH:
        variant = {"batch": "plain", "batch_warp": "warp", "batch_25": "25", "batch_50": "50"}[kernel]
        orig = BT.programs(variant, TWO_OPERAND_MINMAX, PORT_SCHEDULE, PORT_TRIANGLE_TEST, PORT_RAY_SETUP)
        cuda_name = BATCH[kernel]
        bps = meas["blocks_per_sm"][cuda_name]
        prog_regs = max(p.n_regs for p in orig.values())
        cfg = scaled_preset(gpu_name, n_sm, bps, prog_regs).with_(**overrides)
        relabeled = {k: _relabel_memory(p) for k, p in orig.items()}
        pkey = BT.program_key(variant, TWO_OPERAND_MINMAX, PORT_SCHEDULE, PORT_TRIANGLE_TEST, PORT_RAY_SETUP)
        BT.PROGRAMS[pkey] = relabeled
        try:
            dev = warm_device(cfg)
            addrs = DF.upload_scene(dev, work.bvh)
            run = BT.trace_batch(dev, work.bvh, rays, scene_addrs=addrs, collect=variant,
                                 two_operand_minmax=TWO_OPERAND_MINMAX, port_schedule=PORT_SCHEDULE,
                                 port_triangle_test=PORT_TRIANGLE_TEST, port_ray_setup=PORT_RAY_SETUP)
        finally:
            BT.PROGRAMS[pkey] = orig
        stats = [st for _, st in run.launches]
        progs = [relabeled[ph] for ph, _ in run.launches]
        origs = [orig[ph] for ph, _ in run.launches]
        extra = {"passes": run.passes,
                 "cycles_by_phase": {ph: sum(st.cycles for p2, st in run.launches if p2 == ph)
                                     for ph in ("collect", "compact", "intersect")}}
    else:
        orig = DF.build_kernel(kernel, two_operand_minmax=TWO_OPERAND_MINMAX, port_schedule=PORT_SCHEDULE,
                               port_triangle_test=PORT_TRIANGLE_TEST, port_ray_setup=PORT_RAY_SETUP,
                               port_tris_reload=PORT_TRIS_RELOAD, port_warp_vote=PORT_WARP_VOTE)
        prog = _relabel_memory(orig)
        bps = meas["blocks_per_sm"][kernel]
        cfg = scaled_preset(gpu_name, n_sm, bps, orig.n_regs).with_(**overrides)
        dev = warm_device(cfg)
        addrs = DF.upload_scene(dev, work.bvh)
        run = DF.trace(dev, kernel, work.bvh, rays, scene_addrs=addrs, program=prog)
        stats, progs, origs = [run.stats], [prog], [orig]
        extra = {"grid": run.grid}
    ref = gen_rays.reference
    subset = SimpleNamespace(reference=SimpleNamespace(tri=ref.tri[idx], t=ref.t[idx]))
    check_hits(run, subset, f"{kernel} on {scene} generation {gen} ({len(idx)} rays)")
    occ = stats[0].occupancy
    rec = sim_metrics(stats, progs, origs, len(idx) * full_sms / n_sm)
    rec |= {"gpu": gpu_name, "n_sm": n_sm, "full_sms": full_sms, "rays": int(len(idx)), "validated": True,
            "two_operand_minmax": TWO_OPERAND_MINMAX, "port_schedule": PORT_SCHEDULE, "port_triangle_test": PORT_TRIANGLE_TEST,
            **({"port_ray_setup": True} if PORT_RAY_SETUP else {}),
            **({"port_tris_reload": True} if PORT_TRIS_RELOAD and kernel not in BATCH else {}),
            **({"port_warp_vote": True} if PORT_WARP_VOTE and kernel in SPECULATIVE else {}),
            "config": {k: cfg.to_dict()[k] for k in ("alu_lanes_per_scheduler", "l2_bank_bytes_per_cycle",
                                                      "dram_bytes_per_cycle", "registers_per_sm", "mshrs_per_sm",
                                                      "const_latency", "taken_branch_latency",
                                                      "divergent_branch_latency", "l2_hit_latency",
                                                      "dram_latency", "l1_load_cycles_per_word",
                                                      "l1_vector_load_latency", "l1_load_group_latency",
                                                      "l1_data_stage_pipelined", "warpsync_latency")},
            **({"overrides": overrides} if overrides else {}),
            "blocks_per_sm": occ["blocks_per_sm"], "theoretical_occupancy": occ["theoretical_occupancy"],
            "registers_sim": max(p.n_regs for p in origs), "sim_wall_s": time.time() - t0} | extra
    return key(scene, gen, kernel), rec


def parse_sets(items: list[str]) -> dict:
    """FIELD=VALUE pairs (VALUE as JSON) -> {FIELD: value}; a malformed pair is an error."""
    out = {}
    for it in items:
        field, sep, value = it.partition("=")
        if not sep or not field:
            raise SystemExit(f"--set {it!r}: expected FIELD=VALUE")
        try:
            out[field] = json.loads(value)
        except json.JSONDecodeError:
            raise SystemExit(f"--set {it!r}: VALUE must be JSON (true, 2.5, \"x\")") from None
    return out


def simulate(measured: str, out: str, n_sm: int, jobs: int, only: list[str] | None = None,
             skip: list[str] | None = None, overrides: dict | None = None) -> None:
    """Every measured configuration not yet in `out` (overrides: preset fields to change, recorded)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    res = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    mixed = [k for k, r in res.items() if r.get("overrides", {}) != (overrides or {})]
    if mixed:  # resuming with other overrides would mix two models in one file
        raise SystemExit(f"{out}: {len(mixed)} records (e.g. {mixed[0]}) were simulated with overrides "
                         f"{res[mixed[0]].get('overrides', {})}, not {overrides or {}}: use another file")
    meas = json.loads(Path(measured).read_text())
    # the kernels the study compares first, so that an interrupted sweep covers every scene and generation
    first = ("while_while", "speculative_1", "dynamic_fetch_50", "batch", "persistent", "if_if")
    order = sorted(configs(), key=lambda c: (first.index(c[2]) if c[2] in first else len(first), c[0], c[1]))
    todo = [(s, g, k, n_sm, measured, overrides or {}) for s, g, k in order
            if key(s, g, k) in meas["configs"] and f"{key(s, g, k)}@{n_sm}" not in res
            and (not only or any(o in key(s, g, k) for o in only)) and not (skip and key(s, g, k) in skip)]
    if not BATCH_PORT_CURRENT and any(t[2] in BATCH for t in todo):
        # the measured CUDA port collects leaves with the loop from before batch.py's fix: a
        # simulation of today's programs would compare two different programs
        print("skipping batch tracing: gpu_kernels.cu's leaf collection predates batch.py's "
              "(the committed batch records simulate the port's loop)", flush=True)
        todo = [t for t in todo if t[2] not in BATCH]
    print(f"{len(todo)} configurations to simulate on {n_sm} SMs", flush=True)
    with ProcessPoolExecutor(jobs) as ex:  # each record written as it completes: a cut-off sweep keeps them
        for fut in as_completed([ex.submit(simulate_one, t) for t in todo]):
            k, rec = fut.result()
            res[f"{k}@{n_sm}"] = rec
            write_json_atomic(out, res)
            print(f"{k:32s} {rec['mrays_per_s']:9.1f} Mrays/s  K {rec['warp_execution_efficiency']:.3f}  "
                  f"({rec['sim_wall_s']:.1f} s)", flush=True)


# ---- the comparison --------------------------------------------------------------------------------------------
COMPARED = ("mrays_per_s", "warp_execution_efficiency", "issue_slot_utilization", "l1_hit_rate", "l2_hit_rate",
            "global_load_sectors_per_request", "sectors_per_request", "dram_gbps", "achieved_occupancy")


def pearson(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(np.corrcoef(x, y)[0, 1])


def queued_speed(m: dict, q: dict | None) -> dict:
    """The measured speed without the host's launch latency: `measure-queued` timed every configuration
    on one card both as `measure` does (isolated) and behind a spin kernel (queued); the time it saved
    per ray (a host cost per launch, the same on either card) taken from this record's time per ray,
    and that card's queued / isolated speed."""
    if not q or not q.get("validated"):
        return {}
    iso, que = q["isolated"]["mrays_per_s"], q["queued"]["mrays_per_s"]
    return {"mrays_per_s_queued": 1.0 / (1.0 / m["mrays_per_s"] - (1.0 / iso - 1.0 / que)), "queued_gain": que / iso}


def active_occupancy(sim: dict) -> float:
    """A simulated record's achieved occupancy as ncu defines it: resident warps per scheduler cycle that
    has a resident warp, over the warps a scheduler holds. Records from before the field have the
    all-cycle figure (resident warp cycles over all cycles of all SMs) and the active fraction of the
    schedulers' cycles, whose quotient is the same number (both count every scheduler every cycle)."""
    if "achieved_occupancy_active" in sim:
        return sim["achieved_occupancy_active"]
    return sim["achieved_occupancy"] / sim["active_fraction"] if sim["active_fraction"] else 0.0


def compare(measured: dict, ncu: dict, simulated: dict, n_sm=COMPARED_SMS, queued: dict | None = None) -> dict:
    """Rows of (configuration, measured, simulated) with errors, Pearson r and per-generation
    rankings. n_sm: the simulated SM count to compare, or several in order of preference (each
    configuration takes the first one simulated). queued: a `measure-queued` record (its speeds
    without the launch latency, queued_speed)."""
    prefs = (n_sm,) if isinstance(n_sm, int) else tuple(n_sm)
    rows = []
    for s, g, k in configs():
        kk = key(s, g, k)
        m = measured["configs"].get(kk)
        sim = next((simulated[f"{kk}@{n}"] for n in prefs if f"{kk}@{n}" in simulated), None)
        if m is None or sim is None:
            continue
        n = ncu_derived(ncu[kk]) if kk in ncu else {}
        n |= queued_speed(m, queued["configs"].get(kk) if queued else None)
        speed = kernel_time_speed(m, n)
        if speed is not None:
            n["mrays_per_s_kernel_time"] = speed
            n["event_minus_kernel_us_per_launch"] = (m["kernel_ms"] - n["ncu_ms"]) * 1e3 / ncu[kk].get("launches", 1)
        sim_dram_gbps = sim["dram_bytes"] * (sim.get("full_sms", 132) / sim["n_sm"]) / sim["time_s"] / 1e9
        rows.append({"config": kk, "scene": s, "generation": g, "kernel": k, "sim_n_sm": sim["n_sm"],
                     "measured": {"mrays_per_s": m["mrays_per_s"], "step_efficiency": m["count_run"]["step_efficiency"],
                                  "test_efficiency": m["count_run"]["test_efficiency"],
                                  "validated": m["validated"] and m["count_run"]["validated"], **n},
                     "simulated": {**{c: sim.get(c) for c in COMPARED if c in sim}, "dram_gbps": sim_dram_gbps,
                                   "step_efficiency": sim["step_efficiency"], "test_efficiency": sim["test_efficiency"],
                                   "stall_groups": sim["stall_groups"], "top_stalls": sim["top_stalls"],
                                   "l2_busy": sim["l2_busy"], "dram_busy": sim["dram_busy"],
                                   "l1_tag_busy": sim.get("l1_tag_busy", 0.0),
                                   "achieved_occupancy": active_occupancy(sim),
                                   "achieved_occupancy_elapsed": sim["achieved_occupancy"],
                                   "warp_insts": sim["warp_insts"] * sim.get("full_sms", 132) / sim["n_sm"]}})
    for r in rows:
        m, sm = r["measured"], r["simulated"]
        r["speed_error"] = sm["mrays_per_s"] / m["mrays_per_s"] - 1
        if m.get("mrays_per_s_kernel_time"):
            r["speed_error_kernel_time"] = sm["mrays_per_s"] / m["mrays_per_s_kernel_time"] - 1
        if m.get("mrays_per_s_queued"):
            r["speed_error_queued"] = sm["mrays_per_s"] / m["mrays_per_s_queued"] - 1
        if m.get("warp_insts"):
            # the simulator's speed had it executed the GPU's SASS instruction count at its own rate:
            # separates the timing model from the programs' instruction counts (builder vs nvcc)
            r["speed_error_per_instruction"] = sm["mrays_per_s"] * sm["warp_insts"] / m["warp_insts"] / m["mrays_per_s"] - 1
            if m.get("mrays_per_s_kernel_time"):
                # both corrections: the GPU's instruction count over ncu's kernel duration, i.e. the
                # simulated against the measured time per SASS instruction; what is left is the timing model's
                r["speed_error_per_instruction_kernel_time"] = (sm["mrays_per_s"] * sm["warp_insts"] / m["warp_insts"]
                                                                / m["mrays_per_s_kernel_time"] - 1)
            # limiter verdicts: ncu's SM vs memory throughput (% of peak); the simulator's issue-slot
            # use vs its busiest memory level
            r["limiter_measured"] = "compute" if m["sm_throughput_pct"] >= m["memory_throughput_pct"] else "memory"
            r["limiter_simulated"] = ("compute" if sm["issue_slot_utilization"] >= max(sm["l2_busy"], sm["dram_busy"],
                                                                                       sm["l1_tag_busy"])
                                      else "memory")
    summary = {"configs": len(rows)}
    if rows:
        summary["pearson_mrays"] = pearson([r["measured"]["mrays_per_s"] for r in rows],
                                           [r["simulated"]["mrays_per_s"] for r in rows])
        summary["within_15pct"] = sum(abs(r["speed_error"]) <= 0.15 for r in rows)
        summary["median_abs_speed_error"] = float(np.median([abs(r["speed_error"]) for r in rows]))
        wee = [(r["measured"].get("warp_execution_efficiency"), r["simulated"]["warp_execution_efficiency"]) for r in rows
               if r["measured"].get("warp_execution_efficiency") is not None]
        summary["wee_within_3pts"] = sum(abs(a - b) <= 0.03 for a, b in wee)
        summary["wee_compared"] = len(wee)
        spr = [(r["measured"].get("global_load_sectors_per_request"), r["simulated"]["global_load_sectors_per_request"])
               for r in rows if r["measured"].get("global_load_sectors_per_request") is not None]
        summary["spr_within_15pct"] = sum(abs(b / a - 1) <= 0.15 for a, b in spr if a)
        summary["spr_compared"] = len(spr)
        occ = [(r["measured"]["achieved_occupancy"], r["simulated"]) for r in rows
               if r["measured"].get("achieved_occupancy") is not None]
        summary["occupancy_within_005"] = sum(abs(b["achieved_occupancy"] - a) <= 0.05 for a, b in occ)
        summary["occupancy_elapsed_within_005"] = sum(abs(b["achieved_occupancy_elapsed"] - a) <= 0.05 for a, b in occ)
        summary["occupancy_compared"] = len(occ)
        if occ:
            summary["median_occupancy_diff"] = float(np.median([b["achieved_occupancy"] - a for a, b in occ]))
        summary["ranking"] = rankings(rows, "mrays_per_s")
        lim = [r for r in rows if "limiter_measured" in r]
        summary["limiter_agree"] = sum(r["limiter_measured"] == r["limiter_simulated"] for r in lim)
        summary["limiter_compared"] = len(lim)
        kt = [r["speed_error_kernel_time"] for r in rows if "speed_error_kernel_time" in r]
        summary["within_15pct_kernel_time"] = sum(abs(e) <= 0.15 for e in kt)
        summary["kernel_time_compared"] = len(kt)
        if kt:
            summary["median_speed_error_kernel_time"] = float(np.median(kt))
            summary["median_event_overhead_us_per_launch"] = float(np.median(
                [r["measured"]["event_minus_kernel_us_per_launch"] for r in rows if "speed_error_kernel_time" in r]))
        qe = [r for r in rows if "speed_error_queued" in r]
        summary["queued_compared"] = len(qe)
        if qe:
            summary["within_15pct_queued"] = sum(abs(r["speed_error_queued"]) <= 0.15 for r in qe)
            summary["median_speed_error_queued"] = float(np.median([r["speed_error_queued"] for r in qe]))
            summary["queued_gain_median"] = float(np.median([r["measured"]["queued_gain"] for r in qe]))
            summary["queued_gain_range"] = [float(min(r["measured"]["queued_gain"] for r in qe)),
                                            float(max(r["measured"]["queued_gain"] for r in qe))]
            qrank = rankings(qe, "mrays_per_s_queued")
            summary["same_fastest_queued"] = sum(v["same_fastest"] for v in qrank.values())
            summary["queued_scene_generations"] = len(qrank)
            for fam, ks in (("depth_first", set(DF_KERNELS)), ("batch", set(BATCH))):
                e = [r["speed_error_queued"] for r in qe if r["kernel"] in ks]
                if e:
                    summary[f"queued_{fam}"] = {"within_15pct": sum(abs(x) <= 0.15 for x in e), "configs": len(e),
                                                "median": float(np.median(e))}
        per_inst = [r["speed_error_per_instruction"] for r in rows if "speed_error_per_instruction" in r]
        summary["within_15pct_per_instruction"] = sum(abs(e) <= 0.15 for e in per_inst)
        summary["per_instruction_compared"] = len(per_inst)
        both = {}
        for g in GENERATIONS:
            e = [r["speed_error_per_instruction_kernel_time"] for r in rows
                 if r["generation"] == g and "speed_error_per_instruction_kernel_time" in r]
            if e:
                both[g] = {"within_15pct": sum(abs(x) <= 0.15 for x in e), "configs": len(e),
                           "median": float(np.median(e)), "min": float(min(e)), "max": float(max(e))}
        summary["per_instruction_kernel_time_by_generation"] = both
        by_gen = {}
        for g in GENERATIONS:
            e = [r["speed_error"] for r in rows if r["generation"] == g]
            by_gen[g] = {"median_speed_error": float(np.median(e)), "within_15pct": sum(abs(x) <= 0.15 for x in e),
                         "configs": len(e)}
        summary["by_generation"] = by_gen
    return {"rows": rows, "summary": summary}


def rankings(rows: list[dict], measured_speed: str) -> dict:
    """Per scene-generation: the fastest kernel by the measured speed `measured_speed` and by the
    simulated one, whether they agree, and the Spearman rank correlation of the two speeds."""
    rank = {}
    for s in SCENES:
        for g in GENERATIONS:
            rs = [r for r in rows if r["scene"] == s and r["generation"] == g]
            if not rs:
                continue
            fm = max(rs, key=lambda r: r["measured"][measured_speed])["kernel"]
            fs = max(rs, key=lambda r: r["simulated"]["mrays_per_s"])["kernel"]
            rank[f"{s}/{g}"] = {"fastest_measured": fm, "fastest_simulated": fs, "same_fastest": fm == fs,
                                "spearman": spearman([r["measured"][measured_speed] for r in rs],
                                                     [r["simulated"]["mrays_per_s"] for r in rs])}
    return rank


def spearman(x, y) -> float:
    rx = np.argsort(np.argsort(x))
    ry = np.argsort(np.argsort(y))
    return pearson(rx, ry)


def table(cmp: dict) -> str:
    """Markdown: one row per configuration."""
    lines = ["| scene | gen | kernel | Mrays/s GPU | sim | error | error (queued) | K GPU | sim | issue util GPU | sim "
             "| L1 hit GPU | sim | L2 hit GPU | sim | gld sect/req GPU | sim | DRAM GB/s GPU | sim | simulated SMs |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)
    for r in cmp["rows"]:
        m, s = r["measured"], r["simulated"]
        lines.append(f"| {r['scene']} | {r['generation']} | {r['kernel']} | {f(m['mrays_per_s'], '.0f')} | "
                     f"{f(s['mrays_per_s'], '.0f')} | {r['speed_error']:+.0%} | "
                     f"{format(r['speed_error_queued'], '+.0%') if 'speed_error_queued' in r else '-'} | "
                     f"{f(m.get('warp_execution_efficiency'), '.3f')} | {f(s['warp_execution_efficiency'], '.3f')} | "
                     f"{f(m.get('issue_slot_utilization'), '.2f')} | {f(s['issue_slot_utilization'], '.2f')} | "
                     f"{f(m.get('l1_hit_rate'), '.2f')} | {f(s['l1_hit_rate'], '.2f')} | "
                     f"{f(m.get('l2_hit_rate'), '.2f')} | {f(s['l2_hit_rate'], '.2f')} | "
                     f"{f(m.get('global_load_sectors_per_request'), '.2f')} | "
                     f"{f(s['global_load_sectors_per_request'], '.2f')} | "
                     f"{f(m.get('dram_gbps'), '.0f')} | {f(s['dram_gbps'], '.0f')} | {r['sim_n_sm']} |")
    return "\n".join(lines)


DOC_BEGIN, DOC_END = "<!-- timing-correlation:begin -->", "<!-- timing-correlation:end -->"


def kernel_time_speed(m: dict, n: dict) -> float | None:
    """A measured configuration's rays over ncu's kernel duration (n = ncu_derived of its profile:
    gpu__time_duration summed over the launches), i.e. without the launch overhead that the CUDA
    events around each launch include; None without both."""
    if n.get("ncu_ms", 0) > 0 and m.get("kernel_ms"):
        return m["mrays_per_s"] * m["kernel_ms"] / n["ncu_ms"]
    return None


def doc_block(text: str, begin: str, end: str) -> str:
    """The generated block of a docs page between its begin and end markers."""
    return text[text.index(begin) + len(begin):text.index(end)]


def write_doc_block(doc, begin: str, end: str, block: str) -> None:
    """Rewrite a docs page's generated block (between the markers) with `block`."""
    text = Path(doc).read_text()
    i, j = text.index(begin) + len(begin), text.index(end)
    Path(doc).write_text(text[:i] + "\n" + block + "\n" + text[j:])


def adoption_rows(measured: dict, ncu: dict, after: dict, before: dict, n_sm=COMPARED_SMS,
                  queued: dict | None = None, extra_groups=()) -> list[dict]:
    """The comparison before (`before`: the simulated records of the study's step order on the presets
    without the measured costs) and after adopting the port's step order and the costs, per group of
    configurations: within 15% of the measured speed (by events, over ncu's kernel duration and, with
    `queued`, without the launch latency) and the median signed error. extra_groups: more (name, row
    predicate) pairs."""
    cb, ca = compare(measured, ncu, before, n_sm, queued), compare(measured, ncu, after, n_sm, queued)
    groups = [("all", lambda r: True), ("depth-first", lambda r: r["kernel"] not in BATCH),
              ("batch tracing", lambda r: r["kernel"] in BATCH)] + \
        [(f"generation {g}", lambda r, g=g: r["generation"] == g) for g in GENERATIONS] + list(extra_groups)
    out = []
    for name, sel in groups:
        rec = {"group": name}
        for tag, c in (("before", cb), ("after", ca)):
            rows = [r for r in c["rows"] if sel(r)]
            kt = [r["speed_error_kernel_time"] for r in rows if "speed_error_kernel_time" in r]
            rec[tag] = {"configs": len(rows), "within_15pct": sum(abs(r["speed_error"]) <= 0.15 for r in rows),
                        "median_error": float(np.median([r["speed_error"] for r in rows])),
                        "kernel_time_compared": len(kt), "kernel_time_within_15pct": sum(abs(e) <= 0.15 for e in kt),
                        "median_error_kernel_time": float(np.median(kt)) if kt else None}
            qe = [r["speed_error_queued"] for r in rows if "speed_error_queued" in r]
            if qe:
                rec[tag] |= {"queued_compared": len(qe), "queued_within_15pct": sum(abs(e) <= 0.15 for e in qe),
                             "median_error_queued": float(np.median(qe))}
        out.append(rec)
    return out


def adoption_markdown(rows: list[dict]) -> str:
    queued = any("queued_compared" in r["after"] for r in rows)
    lines = ["| configurations | within 15% (events) before / after | median error before / after | "
             "within 15% of ncu's kernel time before / after | median before / after |"
             + (" within 15% without the launch latency (queued) before / after | median before / after |"
                if queued else ""), "|---|---:|---:|---:|---:|" + ("---:|---:|" if queued else "")]
    for r in rows:
        b, a = r["before"], r["after"]
        kt = (f"{b['kernel_time_within_15pct']} / {a['kernel_time_within_15pct']} of {a['kernel_time_compared']} | "
              f"{b['median_error_kernel_time']:+.1%} / {a['median_error_kernel_time']:+.1%}") \
            if a["kernel_time_compared"] else "- | -"
        q = ""
        if queued:
            q = (f" {b['queued_within_15pct']} / {a['queued_within_15pct']} of {a['queued_compared']} | "
                 f"{b['median_error_queued']:+.1%} / {a['median_error_queued']:+.1%} |") \
                if "queued_compared" in a and "queued_compared" in b else " - | - |"
        lines.append(f"| {r['group']} | {b['within_15pct']} / {a['within_15pct']} of {a['configs']} | "
                     f"{b['median_error']:+.1%} / {a['median_error']:+.1%} | {kt} |" + q)
    return "\n".join(lines)


VOTE_DOC_BEGIN, VOTE_DOC_END = "<!-- warp-vote:begin -->", "<!-- warp-vote:end -->"


def warp_vote_markdown(measured: dict, ncu: dict, after: dict, before: dict, queued: dict, n_sm=COMPARED_SMS) -> str:
    """The port's warp vote adopted (build_kernel's port_warp_vote): before / after per group, the
    speculative kernels by generation, their instruction ratio to the GPU's, and the rankings."""
    spec = [(f"speculative and dynamic fetch, generation {g}", lambda r, g=g: r["kernel"] in SPECULATIVE
             and r["generation"] == g) for g in GENERATIONS]
    rows = adoption_rows(measured, ncu, after, before, n_sm, queued, spec)
    cb, ca = compare(measured, ncu, before, n_sm, queued), compare(measured, ncu, after, n_sm, queued)
    ratio = {tag: float(np.median([r["measured"]["warp_insts"] / r["simulated"]["warp_insts"] for r in c["rows"]
                                   if r["kernel"] in SPECULATIVE and "warp_insts" in r["measured"]]))
             for tag, c in (("before", cb), ("after", ca))}
    rb, ra = ranking_reproducibility(measured, before, queued, n_sm), ranking_reproducibility(measured, after, queued, n_sm)
    same = {tag: (sum(v["same_fastest"] for v in c["summary"]["ranking"].values()), c["summary"]["same_fastest_queued"])
            for tag, c in (("before", cb), ("after", ca))}
    return "\n".join([adoption_markdown(rows), "",
                      f"The GPU executes {ratio['before']:.3f}x / {ratio['after']:.3f}x the simulated warp instructions of "
                      "the speculative and dynamic-fetch kernels (median over their profiled configurations, before / "
                      f"after). The same fastest kernel per scene-generation: by events {same['before'][0]} / "
                      f"{same['after'][0]} of 6, by the transferred queued speed {same['before'][1]} / {same['after'][1]}, "
                      f"where the card's three measurements agree {rb['same_fastest_where_decidable']} / "
                      f"{ra['same_fastest_where_decidable']} of {ra['decidable']}; the simulated fastest within the band "
                      f"{rb['simulated_in_band']} / {ra['simulated_in_band']} of 6."])


PHASES = ("collect", "compact", "intersect")
PHASE_DOC_BEGIN, PHASE_DOC_END = "<!-- batch-phases:begin -->", "<!-- batch-phases:end -->"
QUEUED_DOC_BEGIN, QUEUED_DOC_END = "<!-- queued-by-card:begin -->", "<!-- queued-by-card:end -->"


def queued_card_rows(measured: dict, ncu: dict, simulated: dict, queued: dict, n_sm=COMPARED_SMS) -> list[dict]:
    """Per group of configurations, the simulated speed against the speed without the host's launch
    latency, three ways: for each measure-queued record in `queued` ({label: record}), the time per ray
    it saved taken from the measured time per ray (queued_speed, as the generated block does), and for
    each, its own queued speed directly; with each record's queued / isolated speed and its isolated
    speed against `measured`'s."""
    groups = (("all", lambda r: True), ("depth-first", lambda r: r["kernel"] not in BATCH),
              ("batch tracing", lambda r: r["kernel"] in BATCH),
              *((f"generation {g}", (lambda g: lambda r: r["generation"] == g)(g)) for g in GENERATIONS))
    out = []
    for label, q in queued.items():
        rows = compare(measured, ncu, simulated, n_sm, q)["rows"]
        for gname, pick in groups:
            sel = [r for r in rows if pick(r) and "speed_error_queued" in r]
            if not sel:
                continue
            qc = [q["configs"][r["config"]] for r in sel]
            transfer = [r["speed_error_queued"] for r in sel]
            direct = [r["simulated"]["mrays_per_s"] / c["queued"]["mrays_per_s"] - 1 for r, c in zip(sel, qc)]
            iso = [c["isolated"]["mrays_per_s"] / measured["configs"][r["config"]]["mrays_per_s"] for r, c in zip(sel, qc)]
            out.append({"card": label, "device": q["device"], "measured_at": q["measured_at"], "group": gname,
                        "configs": len(sel),
                        "queued_gain_median": float(np.median([r["measured"]["queued_gain"] for r in sel])),
                        "isolated_vs_measured_median": float(np.median(iso)),
                        "within_15pct_transfer": sum(abs(e) <= 0.15 for e in transfer),
                        "median_error_transfer": float(np.median(transfer)),
                        "within_15pct_direct": sum(abs(e) <= 0.15 for e in direct),
                        "median_error_direct": float(np.median(direct))})
    return out


def queued_card_markdown(rows: list[dict]) -> str:
    lines = ["| card (measure-queued) | configurations | queued / isolated speed (median) | its isolated speed / "
             "timing_measured.json's (median) | within 15%: measured time per ray less the saved time | median "
             "error | within 15% of its queued speed | median error |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['device']} ({r['measured_at'][:16]}) | {r['group']} ({r['configs']}) | "
                     f"{r['queued_gain_median']:.3f} | {r['isolated_vs_measured_median']:.3f} | "
                     f"{r['within_15pct_transfer']} | {r['median_error_transfer']:+.1%} | {r['within_15pct_direct']} | "
                     f"{r['median_error_direct']:+.1%} |")
    return "\n".join(lines)

RANK_DOC_BEGIN, RANK_DOC_END = "<!-- ranking-reproducibility:begin -->", "<!-- ranking-reproducibility:end -->"
RANK_BAND_QUANTILE = 0.9  # the band: this quantile of a kernel's speed change against its peers between sessions


def ranking_reproducibility(measured: dict, simulated: dict, queued: dict, n_sm=COMPARED_SMS) -> dict:
    """How far the card ranks its own kernels the same way twice, against which the simulator's ranking
    is judged. Three measurements of every configuration on one card: `measured`'s CUDA events (one
    session), `queued`'s isolated launches (the same method, another session) and its queued launches
    (no host launch latency, the speed the simulator models). Per scene-generation: each measurement's
    fastest kernel and whether all three agree (only then does the card name one fastest kernel); the
    kernels within the band of the queued measurement's fastest (the band: RANK_BAND_QUANTILE of
    |r / median r - 1| over all configurations, r = isolated / events speed, the median taken per
    scene-generation so that a drift common to a session's kernels is not counted as rank noise); the
    simulated fastest, and Spearman rank correlations GPU against GPU (events vs queued) and simulator
    against GPU (queued)."""
    if measured.get("device") != queued.get("device"):
        raise ValueError(f"ranking_reproducibility compares one card with itself: the events record is the "
                         f"{measured.get('device')}'s, the queued one the {queued.get('device')}'s")
    rows = compare(measured, {}, simulated, n_sm)["rows"]
    sessions = {"events": lambda r: measured["configs"][r["config"]]["mrays_per_s"],
                "isolated": lambda r: queued["configs"][r["config"]]["isolated"]["mrays_per_s"],
                "queued": lambda r: queued["configs"][r["config"]]["queued"]["mrays_per_s"]}
    rows = [r for r in rows if queued["configs"].get(r["config"], {}).get("validated")]
    dev = []
    groups = {}
    for r in rows:
        groups.setdefault(f"{r['scene']}/{r['generation']}", []).append(r)
    for rs in groups.values():
        ratio = np.array([sessions["isolated"](r) / sessions["events"](r) for r in rs])
        dev += list(np.abs(ratio / np.median(ratio) - 1))
    band = float(np.quantile(dev, RANK_BAND_QUANTILE))
    out = {}
    for sg, rs in groups.items():
        speed = {name: {r["kernel"]: f(r) for r in rs} for name, f in sessions.items()}
        fastest = {name: max(v, key=v.get) for name, v in speed.items()}
        sim = {r["kernel"]: r["simulated"]["mrays_per_s"] for r in rs}
        fs = max(sim, key=sim.get)
        top = max(speed["queued"].values())
        tied = sorted((k for k, v in speed["queued"].items() if v >= top * (1 - band)), key=lambda k: -speed["queued"][k])
        kernels = list(sim)
        agree = len(set(fastest.values())) == 1
        out[sg] = {"fastest": fastest, "agree": agree, "tied": tied, "fastest_simulated": fs,
                   "simulated_in_band": fs in tied, "same_fastest": agree and fs == fastest["queued"],
                   # the simulated speed of the card's fastest (queued) against the simulated fastest's
                   "simulated_gap": 1 - sim[fastest["queued"]] / sim[fs],
                   "spearman_gpu": spearman([speed["events"][k] for k in kernels], [speed["queued"][k] for k in kernels]),
                   "spearman_sim": spearman([speed["queued"][k] for k in kernels], [sim[k] for k in kernels])}
    pairs = {f"{a}/{b}": sum(v["fastest"][a] == v["fastest"][b] for v in out.values())
             for a, b in (("events", "isolated"), ("events", "queued"), ("isolated", "queued"))}
    return {"band": band, "band_quantile": RANK_BAND_QUANTILE, "median_rank_noise": float(np.median(dev)),
            "scene_generations": out, "gpu_pairs_same_fastest": pairs,
            "decidable": sum(v["agree"] for v in out.values()),
            "same_fastest_where_decidable": sum(v["same_fastest"] for v in out.values()),
            "simulated_in_band": sum(v["simulated_in_band"] for v in out.values()),
            "events_at": measured.get("measured_at"), "queued_at": queued.get("measured_at"),
            "device": queued.get("device")}


def ranking_markdown(rr: dict) -> str:
    n = len(rr["scene_generations"])
    pairs = ", ".join(f"{k.replace('/', ' vs ')} {v} of {n}" for k, v in rr["gpu_pairs_same_fastest"].items())
    lines = [f"The {rr['device']}'s three measurements of every configuration (CUDA events, {rr['events_at'][:10]}; "
             f"`measure-queued`'s isolated and queued launches, {rr['queued_at'][:10]}) name the same fastest kernel "
             f"as each other in: {pairs}. All three agree in **{rr['decidable']} of {n}** scene-generations, and "
             f"there the simulator names it too in **{rr['same_fastest_where_decidable']} of {rr['decidable']}**. "
             f"Between two sessions a kernel's speed moves against its scene-generation's others by "
             f"{rr['median_rank_noise']:.1%} (median; {rr['band_quantile']:.0%} within {rr['band']:.1%}, the band "
             f"below): the simulated fastest kernel is within that band of the card's fastest (queued) in "
             f"**{rr['simulated_in_band']} of {n}**.", "",
             f"| scene / generation | fastest: events / isolated / queued | all three agree | within {rr['band']:.1%} of the "
             "fastest (queued) | fastest simulated | in the band | simulated gap of the card's fastest | Spearman GPU "
             "events vs queued | Spearman simulator vs GPU queued |",
             "|---|---|---|---|---|---|---:|---:|---:|"]
    for sg, v in rr["scene_generations"].items():
        f = v["fastest"]
        lines.append(f"| {sg} | {f['events']} / {f['isolated']} / {f['queued']} | {'yes' if v['agree'] else 'no'} | "
                     f"{', '.join(v['tied'])} | {v['fastest_simulated']} | {'yes' if v['simulated_in_band'] else 'no'} | "
                     f"{v['simulated_gap']:.1%} | {v['spearman_gpu']:.2f} | {v['spearman_sim']:.2f} |")
    return "\n".join(lines)


PIPE_DOC_BEGIN, PIPE_DOC_END = "<!-- pipelined-data-stage:begin -->", "<!-- pipelined-data-stage:end -->"


def l1_stage_fit(ncu: dict, simulated: dict, n_sm: int = 132) -> dict:
    """The simulated L1's busier stage (`l1_tag_busy`) against ncu's L1TEX throughput (% of peak over the
    elapsed cycles), per profiled configuration: {config: (ncu, simulated)} and the median / largest
    absolute difference."""
    pairs = {k: (ncu[k]["l1tex__throughput.avg.pct_of_peak_sustained_elapsed"] / 100,
                 simulated[f"{k}@{n_sm}"]["l1_tag_busy"])
             for k in sorted(ncu) if not k.startswith("_") and f"{k}@{n_sm}" in simulated}
    diffs = [abs(b - a) for a, b in pairs.values()]
    return {"pairs": pairs, "compared": len(pairs), "median_abs_diff": float(np.median(diffs)),
            "max_abs_diff": float(max(diffs)), "median_diff": float(np.median([b - a for a, b in pairs.values()]))}


def pipelined_markdown(measured: dict, ncu: dict, one_stage: dict, pipelined: dict, queued: dict | None,
                       n_sm=COMPARED_SMS) -> str:
    """The L1 data stage pipelined beside the tag stage, on the whole card: the speed before (one stage)
    and after, per group of configurations, the ranking and limiter verdicts, and the L1 stage's busy share
    against ncu's L1TEX throughput."""
    c0 = compare(measured, ncu, one_stage, n_sm, queued)["summary"]
    c1 = compare(measured, ncu, pipelined, n_sm, queued)["summary"]
    f0, f1 = l1_stage_fit(ncu, one_stage), l1_stage_fit(ncu, pipelined)
    same = lambda c: sum(v["same_fastest"] for v in c["ranking"].values())  # noqa: E731
    out = [adoption_markdown(adoption_rows(measured, ncu, pipelined, one_stage, n_sm, queued)), "",
           f"Same fastest kernel by events {same(c0)} / {same(c1)} of {len(c1['ranking'])} scene-generations, "
           f"queued {c0['same_fastest_queued']} / {c1['same_fastest_queued']}; limiter verdicts "
           f"{c0['limiter_agree']} / {c1['limiter_agree']} of {c1['limiter_compared']}; Pearson r "
           f"{c0['pearson_mrays']:.4f} / {c1['pearson_mrays']:.4f}. The L1's busier stage against ncu's L1TEX "
           f"throughput ({f1['compared']} profiled configurations): median difference {f0['median_diff']:+.3f} / "
           f"{f1['median_diff']:+.3f}, median absolute {f0['median_abs_diff']:.3f} / {f1['median_abs_diff']:.3f}, "
           f"largest {f0['max_abs_diff']:.3f} / {f1['max_abs_diff']:.3f} (one stage / pipelined).", "",
           "| configuration | L1TEX throughput (ncu) | one stage | pipelined |", "|---|---:|---:|---:|"]
    for k, (g, b) in f1["pairs"].items():
        out.append(f"| {k} | {g:.2f} | {f0['pairs'][k][1]:.2f} | {b:.2f} |")
    return "\n".join(out)



def ncu_phase_us(csv_path) -> dict:
    """One batch-tracing configuration's ncu CSV (results/h100/ncu/batch_<scene>_<gen>.csv: every launch of
    its host loop, profiled one at a time) -> {phase: summed gpu__time_duration in us, "launches": {phase: n}}."""
    import csv

    rows = list(csv.reader(open(csv_path)))
    start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
    header = rows[start]
    name, dur = header.index("Kernel Name"), header.index("gpu__time_duration.sum")
    out, launches = dict.fromkeys(PHASES, 0.0), dict.fromkeys(PHASES, 0)
    for r in rows[start + 2:]:
        if len(r) != len(header) or not r[name].startswith("batch_"):
            continue
        phase = r[name].split("_")[1]
        out[phase] += float(r[dur].replace(",", "")) / 1e3  # ns -> us
        launches[phase] += 1
    return out | {"launches": launches}


def batch_phase_rows(ncu_dir, simulated: dict, n_sm: int = 132) -> list[dict]:
    """Plain batch tracing per phase: ncu's summed kernel durations (no launch gaps) against the simulated
    cycles of the same phase's launches over the preset's clock, for every configuration ncu profiled."""
    from simt_sim.config import preset

    rows = []
    for csv_path in sorted(Path(ncu_dir).glob("batch_*.csv")):
        scene, gen = csv_path.stem.split("_")[1:]
        rec = simulated.get(f"{scene}/{gen}/batch@{n_sm}")
        if rec is None:
            continue
        mhz = preset(rec["gpu"]).core_mhz
        gpu = ncu_phase_us(csv_path)
        sim = {ph: rec["cycles_by_phase"][ph] / mhz for ph in PHASES}
        rows.append({"config": f"{scene}/{gen}/batch", "launches": gpu["launches"],
                     "gpu_us": {ph: gpu[ph] for ph in PHASES}, "sim_us": sim,
                     "speed_error": {ph: gpu[ph] / sim[ph] - 1 for ph in PHASES},
                     "speed_error_total": sum(gpu[ph] for ph in PHASES) / sum(sim.values()) - 1})
    return rows


def batch_phase_markdown(rows: list[dict]) -> str:
    out = ["| configuration | launches per phase | collect GPU / sim (us) | error | compact GPU / sim | error | "
           "intersect GPU / sim | error | all three: error |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cells = []
        for ph in PHASES:
            cells += [f"{r['gpu_us'][ph]:.0f} / {r['sim_us'][ph]:.0f}", f"{r['speed_error'][ph]:+.0%}"]
        out.append(f"| {r['config']} | {r['launches']['collect']} | " + " | ".join(cells) +
                   f" | {r['speed_error_total']:+.0%} |")
    return "\n".join(out)


def report_markdown(measured: dict, ncu: dict, simulated: dict, n_sm=COMPARED_SMS, before: dict | None = None,
                    previous: dict | None = None, queued: dict | None = None, ports: dict | None = None,
                    warp_states: dict | None = None, ports_queued: dict | None = None,
                    pre_vote: dict | None = None) -> str:
    """The generated block of docs/hardware_correlation.md: targets, rankings, the side-by-side
    table and the whole card against 8 SMs, all from the committed JSON; with `before` (the records
    from before the port's step order and the measured costs were adopted), the change per group;
    with `previous` (the records from before the port's ray setup and triangle-pointer reload), that
    change per group; with `queued` (measure-queued), the speed without the launch latency; with `ports`
    (the records from before the L1 data stage), that change (its queued columns from `ports_queued`, the
    record it was adopted with, where given); with `warp_states` (whole-card records
    whose warp states were sampled on the grid, timing_simulated_warp_states.json), the stall table's
    simulated side from them; with `pre_vote` (the records before the ports' warp vote,
    timing_simulated_pre_vote.json), the L1 data stage's table ends at them, and the old sampling rule's
    shares beside the grid ones come from them (all 84 were sampled by the old rule)."""
    cmp = compare(measured, ncu, simulated, n_sm, queued)
    s = cmp["summary"]
    rr = ranking_reproducibility(measured, simulated, queued, n_sm) \
        if queued and queued.get("device") == measured.get("device") else None
    rows = [r for r in cmp["rows"] if "speed_error_per_instruction" in r]
    ratio = float(np.median([r["measured"]["warp_insts"] / r["simulated"]["warp_insts"] for r in rows]))
    per_inst = float(np.median([r["speed_error_per_instruction"] for r in rows]))
    full = measured["sm_count"]
    by_sms = {}
    for r in cmp["rows"]:
        by_sms.setdefault(r["sim_n_sm"], set()).add(r["kernel"])
    parts = []
    for n, kernels in sorted(by_sms.items(), reverse=True):
        what = "the whole card, every ray" if n == full else \
            f"{n} of the {full} SMs, their share of the rays and of L2 and DRAM bandwidth"
        fam = "depth-first kernels" if not kernels & set(BATCH) else \
            ("batch tracing" if kernels <= set(BATCH) else "kernels")
        parts.append(f"{fam} on {n} SMs ({what})")
    out = [f"Simulated: {'; '.join(parts)}. {s['configs']} configurations, measured on the "
           f"{measured['device']}.", "",
           "| target (issue 12) | result |", "|---|---|",
           f"| Mrays/s within 15% of measured | {s['within_15pct']} of {s['configs']} (median error "
           f"{s['median_abs_speed_error']:+.0%}; Pearson r {s['pearson_mrays']:.3f} across configurations) |",
           f"| same fastest kernel per generation | {sum(v['same_fastest'] for v in s['ranking'].values())} of "
           f"{len(s['ranking'])} scene-generations |",
           *([f"| (same fastest kernel where the card's three measurements name one; the simulated fastest within "
              f"{rr['band']:.1%} of the card's, its own speed change between sessions: "
              f"[how far the card ranks its own kernels](#how-far-the-card-ranks-its-own-kernels-2026-12-24)) | "
              f"{rr['same_fastest_where_decidable']} of {rr['decidable']} (the card's measurements agree in "
              f"{rr['decidable']} of {len(rr['scene_generations'])}); within the band {rr['simulated_in_band']} of "
              f"{len(rr['scene_generations'])} |"] if rr else []),
           *([f"| Mrays/s within 15% of the speed without the host's launch latency (`measure-queued` on the "
              f"{queued['device']}: the time per ray that queuing behind a spin kernel saved there, queued / isolated "
              f"speed {s['queued_gain_range'][0]:.3f}-{s['queued_gain_range'][1]:.3f}, median "
              f"{s['queued_gain_median']:.3f}, taken from the measured time per ray) | "
              f"**{s['within_15pct_queued']} of {s['queued_compared']}** (median {s['median_speed_error_queued']:+.1%}; "
              + "".join(f"{name} {s[f]['within_15pct']} of {s[f]['configs']}, median {s[f]['median']:+.1%}; "
                        for name, f in (("depth-first", "queued_depth_first"), ("batch tracing", "queued_batch"))
                        if f in s)
              + f"same fastest kernel {s['same_fastest_queued']} of {s['queued_scene_generations']}) |"]
             if s.get("queued_compared") else []),
           f"| warp execution efficiency within 3 points | {s['wee_within_3pts']} of {s['wee_compared']} |",
           f"| global-load sectors per request within 15% | {s['spr_within_15pct']} of {s['spr_compared']} |",
           *([f"| (achieved occupancy within 0.05, per scheduler cycle with a resident warp as ncu counts it) | "
              f"{s['occupancy_within_005']} of {s['occupancy_compared']} (simulated minus measured "
              f"{s['median_occupancy_diff']:+.3f}, median; over all cycles, as the engine's `achieved_occupancy`: "
              f"{s['occupancy_elapsed_within_005']}) |"] if s.get("occupancy_compared") else []),
           f"| limiter verdict (ncu SM vs memory throughput) agrees | {s['limiter_agree']} of {s['limiter_compared']} |",
           f"| (speed against ncu's kernel duration, without the launch overhead in the event timing) within 15% | "
           f"{s['within_15pct_kernel_time']} of {s['kernel_time_compared']} (median {s['median_speed_error_kernel_time']:+.0%}; "
           f"the events add {s['median_event_overhead_us_per_launch']:.1f} us per launch, median) |",
           f"| (speed at the GPU's SASS instruction count) within 15% | {s['within_15pct_per_instruction']} of "
           f"{s['per_instruction_compared']} (median {per_inst:+.0%}; the GPU executes {ratio:.2f}x the "
           "simulated warp instructions, median) |",
           "| (both: speed at the GPU's SASS instruction count over ncu's kernel duration, i.e. time per "
           "instruction) within 15% | " + "; ".join(
               f"generation {g}: {v['within_15pct']} of {v['configs']} (median {v['median']:+.0%}, "
               f"{v['min']:+.0%} to {v['max']:+.0%})"
               for g, v in s["per_instruction_kernel_time_by_generation"].items()) + " |", "",
           "| scene / generation | fastest measured | fastest simulated | Spearman rank correlation |",
           "|---|---|---|---:|"]
    for k, v in s["ranking"].items():
        out.append(f"| {k} | {v['fastest_measured']} | {v['fastest_simulated']} | {v['spearman']:.2f} |")
    if before is not None:
        out += ["", "Before and after adopting the port's programs (step order, triangle test), the three measured "
                "costs and the footprint chase's L2 latency (`timing_simulated_study_step.json` against "
                "`timing_simulated.json`; the speed by CUDA events, and over ncu's kernel duration where ncu profiled "
                "the configuration):", "",
                adoption_markdown(adoption_rows(measured, ncu, simulated, before, n_sm))]
    if previous is not None:
        after = ports if ports is not None else simulated
        out += ["", "Before and after adopting the port's ray setup (three IEEE reciprocals in series) and the "
                "depth-first ports' triangle-pointer reload (`timing_simulated_port_test.json` against "
                f"`{'timing_simulated_ports.json' if ports is not None else 'timing_simulated.json'}`):", "",
                adoption_markdown(adoption_rows(measured, ncu, after, previous, n_sm))]
    if ports is not None:
        out += ["", "Before and after the L1 data stage (`timing_simulated_ports.json` against "
                f"`{'timing_simulated_pre_vote.json' if pre_vote is not None else 'timing_simulated.json'}`; the "
                "speed by CUDA events, as measured, and over ncu's kernel duration"
                + (f"; without the launch latency from measure-queued on the {(ports_queued or queued)['device']}"
                   if (ports_queued or queued) else "") + "):", "",
                adoption_markdown(adoption_rows(measured, ncu, pre_vote if pre_vote is not None else simulated, ports,
                                                n_sm, ports_queued or queued))]
    if any(r["kernel"] in BATCH for r in cmp["rows"]) and not all(r["kernel"] in BATCH for r in cmp["rows"]):
        # the depth-first kernels alone (batch rows may come from an older simulation: each record says)
        d = compare(measured, ncu, {k: v for k, v in simulated.items() if k.split("@")[0].split("/")[2] not in BATCH},
                    n_sm)
        ds = d["summary"]
        d_rows = [r for r in d["rows"] if "speed_error_per_instruction" in r]
        out += ["", f"The {ds['configs']} depth-first configurations alone: {ds['within_15pct']} within 15% (median "
                f"error {ds['median_abs_speed_error']:+.0%}, Pearson r {ds['pearson_mrays']:.3f}); the same fastest "
                f"depth-first kernel in {sum(v['same_fastest'] for v in ds['ranking'].values())} of "
                f"{len(ds['ranking'])} scene-generations (Spearman "
                + ", ".join(f"{v['spearman']:.2f}" for v in ds["ranking"].values())
                + f"); warp execution efficiency within 3 points {ds['wee_within_3pts']} of {ds['wee_compared']}, "
                f"sectors per request within 15% {ds['spr_within_15pct']} of {ds['spr_compared']}, limiter verdicts "
                f"{ds['limiter_agree']} of {ds['limiter_compared']}; at the GPU's instruction count "
                f"{ds['within_15pct_per_instruction']} of {ds['per_instruction_compared']} within 15% (median "
                f"{float(np.median([r['speed_error_per_instruction'] for r in d_rows])):+.0%})."]
    out += ["", table(cmp), "",
            "Warp stall reasons, share of warp cycles (GPU: ncu `smsp__warps_issue_stalled_*`, grouped as in "
            "docs/metrics.md; simulator: warp states sampled every 16 cycles"
            + (", from `timing_simulated_warp_states.json`, the same configurations rerun after the samples were put "
               "on a grid (2026-12-24: same cycles; the records of `"
               + ("timing_simulated_pre_vote.json" if pre_vote is not None else "timing_simulated.json")
               + "` were sampled at every visit that issued nothing too, which over-weighted stalls; old shares in "
               "parentheses" + ("; the speculative and dynamic-fetch rows with the ports' warp vote since the "
                                "evening, their old shares from the records before it" if pre_vote is not None else "")
               + ")" if warp_states else "") + "), while-while and dynamic fetch 50%:", "",
            "| configuration | GPU top three | memory GPU / sim | scoreboard | unit busy | not selected | selected |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for r in cmp["rows"]:
        if r["kernel"] not in ("while_while", "dynamic_fetch_50") or "stall_groups" not in r["measured"]:
            continue
        mg, sg = r["measured"]["stall_groups"], r["simulated"]["stall_groups"]
        if pre_vote is not None and f"{r['config']}@{r.get('sim_n_sm', 0)}" in pre_vote:
            sg = pre_vote[f"{r['config']}@{r.get('sim_n_sm', 0)}"]["stall_groups"]
        grid = (warp_states or {}).get(f"{r['config']}@{r.get('sim_n_sm', 0)}")
        top = ", ".join(f"{k} {v:.2f}" for k, v in r["measured"]["top_stalls"])
        groups = ("memory", "scoreboard", "unit_busy", "not_selected", "selected")
        if grid is None:
            out.append(f"| {r['config']} | {top} | " + " | ".join(f"{mg.get(g, 0):.2f} / {sg.get(g, 0):.2f}"
                                                                 for g in groups) + " |")
        else:
            gg = grid["stall_groups"]
            out.append(f"| {r['config']} | {top} | " + " | ".join(
                f"{mg.get(g, 0):.2f} / {gg.get(g, 0):.2f} ({sg.get(g, 0):.2f})" for g in groups) + " |")
    if warp_states:
        # every depth-first configuration with grid samples, by generation: medians of the same shares
        groups = ("memory", "scoreboard", "unit_busy", "not_selected", "selected")
        by_gen = {}
        for r in cmp["rows"]:
            grid = warp_states.get(f"{r['config']}@{r.get('sim_n_sm', 0)}")
            if grid is not None and r["kernel"] not in BATCH and "stall_groups" in r["measured"]:
                by_gen.setdefault(r["generation"], []).append((r["measured"]["stall_groups"], grid["stall_groups"]))
        if any(len(v) > 2 for v in by_gen.values()):
            out += ["", "The same shares over every depth-first configuration with grid samples (median per generation, "
                    "GPU / simulator):", "",
                    "| generation (configurations) | memory | scoreboard | unit busy | not selected | selected |",
                    "|---|---:|---:|---:|---:|---:|"]
            for gen, v in sorted(by_gen.items()):
                out.append(f"| {gen} ({len(v)}) | " + " | ".join(
                    f"{float(np.median([m.get(g, 0) for m, _ in v])):.2f} / {float(np.median([x.get(g, 0) for _, x in v])):.2f}"
                    for g in groups) + " |")
    pairs = [(b, simulated[f"{b}@{SIMULATED_SMS}"], simulated[f"{b}@{full}"]) for b in
             (key(*c) for c in configs()) if f"{b}@{SIMULATED_SMS}" in simulated and f"{b}@{full}" in simulated]
    if pairs:
        gain = [v["mrays_per_s"] / a["mrays_per_s"] - 1 for _, a, v in pairs]
        out += ["", f"The whole card against {SIMULATED_SMS} SMs with their share of the rays and bandwidth (the same "
                f"programs): Mrays/s {min(gain):+.1%} to {max(gain):+.1%} (median {float(np.median(gain)):+.1%}).", "",
                "| configuration | Mrays/s | K | L1 hit | L2 hit | gld sectors/req | active share |",
                "|---|---:|---:|---:|---:|---:|---:|"]
        for base, a, v in pairs:
            out.append(f"| {base} ({SIMULATED_SMS} / {v['n_sm']} SMs) | {a['mrays_per_s']:.0f} / {v['mrays_per_s']:.0f} "
                       f"({v['mrays_per_s'] / a['mrays_per_s'] - 1:+.1%}) | {a['warp_execution_efficiency']:.3f} / "
                       f"{v['warp_execution_efficiency']:.3f} | {a['l1_hit_rate']:.3f} / {v['l1_hit_rate']:.3f} | "
                       f"{a['l2_hit_rate']:.3f} / {v['l2_hit_rate']:.3f} | {a['global_load_sectors_per_request']:.2f} / "
                       f"{v['global_load_sectors_per_request']:.2f} | {a['active_fraction']:.2f} / {v['active_fraction']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    global PORT_RAY_SETUP, PORT_TRIS_RELOAD, PORT_WARP_VOTE  # simulate's switches set them for its worker processes
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pack")
    p.add_argument("folder")
    p.add_argument("--wheels")
    p = sub.add_parser("measure")
    p.add_argument("data")
    p.add_argument("out")
    p.add_argument("--cubin", default="gpu_kernels.cubin")
    p = sub.add_parser("measure-queued", help="every configuration timed isolated and queued (a spin kernel ahead)")
    p.add_argument("data")
    p.add_argument("out")
    p.add_argument("--cubin", default="gpu_kernels.cubin")
    p.add_argument("--kernels", nargs="*")
    p = sub.add_parser("ncu-pass")
    p.add_argument("data")
    p.add_argument("part", choices=("df", "batch"))
    p.add_argument("scene")
    p.add_argument("gen", type=int)
    p.add_argument("manifest")
    p.add_argument("--cubin", default="gpu_kernels.cubin")
    p = sub.add_parser("ncu-metrics")
    p.add_argument("query")
    p.add_argument("part")
    p = sub.add_parser("ncu-regex")
    p.add_argument("part")
    p = sub.add_parser("ncu-parse")
    p.add_argument("csv")
    p.add_argument("manifest")
    p.add_argument("out")
    p = sub.add_parser("simulate")
    p.add_argument("measured")
    p.add_argument("out")
    p.add_argument("--sms", type=int, default=SIMULATED_SMS)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", nargs="*", help="configurations whose key contains one of these")
    p.add_argument("--skip", nargs="*", help="configuration keys (scene/generation/kernel) to leave out")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a preset field to change, repeatable (a JSON value: --set l1_data_stage_pipelined=true; "
                        "applied after the scaling to the simulated SMs, so bandwidths are per simulated card); recorded")
    p.add_argument("--port-ray-setup", action=argparse.BooleanOptionalAction, default=PORT_RAY_SETUP,
                   help="the ports' 1/d (PORT_RAY_SETUP, the default)")
    p.add_argument("--port-tris-reload", action=argparse.BooleanOptionalAction, default=PORT_TRIS_RELOAD,
                   help="the depth-first ports' triangle-pointer reload (PORT_TRIS_RELOAD, the default)")
    p.add_argument("--port-warp-vote", action=argparse.BooleanOptionalAction, default=PORT_WARP_VOTE,
                   help="the speculative step's active-mask vote and warp sync (PORT_WARP_VOTE, the default)")
    p = sub.add_parser("table")
    p.add_argument("measured")
    p.add_argument("ncu")
    p.add_argument("simulated")
    p.add_argument("--sms", type=int, nargs="+", default=list(COMPARED_SMS))
    p.add_argument("--queued", help="a measure-queued record: the speed without the launch latency as well")
    p = sub.add_parser("adopt-depth-first")
    for n in ("measured", "ncu", "new_measured", "new_ncu"):
        p.add_argument(n)
    p.add_argument("--note", required=True)
    sub.add_parser("docs")
    a = ap.parse_args(argv)
    if a.cmd == "pack":
        pack(a.folder, a.wheels)
    elif a.cmd == "measure":
        measure(a.data, a.out, a.cubin)
    elif a.cmd == "measure-queued":
        measure_queued(a.data, a.out, a.cubin, a.kernels)
    elif a.cmd == "ncu-pass":
        ncu_pass(a.data, a.part, a.scene, a.gen, a.manifest, a.cubin)
    elif a.cmd == "ncu-metrics":
        print(ncu_metric_list(a.query, a.part))
    elif a.cmd == "ncu-regex":
        print(ncu_kernel_regex(a.part))
    elif a.cmd == "ncu-parse":
        ncu_parse(a.csv, a.manifest, a.out)
    elif a.cmd == "simulate":
        PORT_RAY_SETUP, PORT_TRIS_RELOAD, PORT_WARP_VOTE = a.port_ray_setup, a.port_tris_reload, a.port_warp_vote
        # (the worker processes fork with them)
        overrides = parse_sets(a.set)
        from simt_sim.config import H100
        H100.with_(**overrides)  # an unknown field or a bad value fails here, not in the workers
        simulate(a.measured, a.out, a.sms, a.jobs, a.only, a.skip, overrides)
    elif a.cmd == "adopt-depth-first":
        adopt_depth_first(a.measured, a.ncu, a.new_measured, a.new_ncu, a.note)
    elif a.cmd == "table":
        load = (lambda p: json.loads(Path(p).read_text()))
        cmp = compare(load(a.measured), load(a.ncu), load(a.simulated), a.sms, load(a.queued) if a.queued else None)
        print(table(cmp))
        print(json.dumps(cmp["summary"], indent=1))
    else:  # docs: rewrite the generated block of docs/hardware_correlation.md
        res = ROOT / "results" / "h100"
        load = (lambda n: json.loads((res / n).read_text()))
        block = report_markdown(load("timing_measured.json"), load("timing_ncu.json"), load("timing_simulated.json"),
                                before=load("timing_simulated_study_step.json"),
                                previous=load("timing_simulated_port_test.json"),
                                queued=load("timing_queued_h100.json"), ports=load("timing_simulated_ports.json"),
                                warp_states=load("timing_simulated_warp_states.json"),
                                ports_queued=load("timing_queued_h200.json"),
                                pre_vote=load("timing_simulated_pre_vote.json"))
        doc = ROOT / "docs" / "hardware_correlation.md"
        write_doc_block(doc, DOC_BEGIN, DOC_END, block)
        write_doc_block(doc, QUEUED_DOC_BEGIN, QUEUED_DOC_END, queued_card_markdown(queued_card_rows(
            load("timing_measured.json"), load("timing_ncu.json"), load("timing_simulated.json"),
            {"h100": load("timing_queued_h100.json"), "h200": load("timing_queued_h200.json")})))
        write_doc_block(doc, VOTE_DOC_BEGIN, VOTE_DOC_END, warp_vote_markdown(
            load("timing_measured.json"), load("timing_ncu.json"), load("timing_simulated.json"),
            load("timing_simulated_pre_vote.json"), load("timing_queued_h100.json")))
        write_doc_block(doc, RANK_DOC_BEGIN, RANK_DOC_END, ranking_markdown(ranking_reproducibility(
            load("timing_measured.json"), load("timing_simulated.json"), load("timing_queued_h100.json"))))
        write_doc_block(doc, PHASE_DOC_BEGIN, PHASE_DOC_END,
                        batch_phase_markdown(batch_phase_rows(res / "ncu", load("timing_simulated.json"))))
        write_doc_block(doc, PIPE_DOC_BEGIN, PIPE_DOC_END,
                        pipelined_markdown(load("timing_measured.json"), load("timing_ncu.json"),
                                           load("timing_simulated_pre_vote.json"),
                                           load("timing_simulated_pipelined.json"),
                                           load("timing_queued_h200.json")))
        print(f"rewrote {doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
