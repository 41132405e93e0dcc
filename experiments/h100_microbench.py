"""Hardware correlation (GPU only): pointer-chase latencies (L1 hit, L2 hit, DRAM), dependent
ALU latency and DRAM bandwidth measured on a real GPU with CuPy, for comparison with the H100
preset. Writes JSON; the committed results live in results/h100/microbench_<gpu>.json and are read by
tests on the CPU (tests/test_320_h100_correlation.py). CI never runs this script.

    python experiments/h100_microbench.py --out results/h100/microbench_h100.json
    python experiments/h100_microbench.py --l2-footprint --out results/h100/l2_footprint_h200.json
    python experiments/h100_microbench.py --l2-under-load --out results/h100/l2_under_load_h200.json
    python experiments/h100_microbench.py --simulate-under-load results/h100/l2_under_load_simulated.json  # CPU
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

CHASE = r"""
extern "C" __global__ void chase(const unsigned int* __restrict__ next, int iters, long long* out, unsigned int* sink)
{
    unsigned int j = 0;
    for (int i = 0; i < iters; i++) j = next[j];          // warm the caches with one pass
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) j = next[j];
    long long t1 = clock64();
    out[0] = t1 - t0;
    sink[0] = j;
}
__device__ __forceinline__ unsigned int chase_cg_loads(const unsigned int* __restrict__ next, int warm_iters, int iters,
                                                       long long* cycles)
{
    // warm_iters dependent ld.global.cg loads (L1 bypassed), then iters more timed from where they ended
    unsigned int j = 0;
    for (int i = 0; i < warm_iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    *cycles = clock64() - t0;
    return j;
}
extern "C" __global__ void chase_cg(const unsigned int* __restrict__ next, int iters, long long* out, unsigned int* sink)
{
    sink[0] = chase_cg_loads(next, iters, iters, out);  // the timed loads continue the cycle past the warm ones
}
extern "C" __global__ void chase_cg_warm(const unsigned int* __restrict__ next, int warm_iters, int iters,
                                         long long* out, unsigned int* sink)
{
    // warm_iters walks the whole cycle once (every line of the table is in L2) before the timed loads
    sink[0] = chase_cg_loads(next, warm_iters, iters, out);
}
extern "C" __global__ void chase_under_load(const unsigned int* __restrict__ next, int warm_iters, int iters,
                                            const uint4* __restrict__ stream, unsigned int n16, long long duration,
                                            long long* out, unsigned long long* loads, unsigned int* sink)
{
    // block 0, thread 0: the footprint chase (ld.global.cg through an L2-resident table); every other block
    // (one per SM: the launch asks for most of the SM's shared memory) streams ld.global.cg 16-B reads of an
    // L2-resident buffer for `duration` of its SM's cycles, which outlasts the chase
    if (blockIdx.x == 0) {
        if (threadIdx.x == 0) sink[0] = chase_cg_loads(next, warm_iters, iters, out);
        return;
    }
    long long start = clock64();
    unsigned int acc = 0, i = (blockIdx.x * blockDim.x + threadIdx.x) % n16;
    unsigned long long n = 0;
    const unsigned int step = gridDim.x * blockDim.x;
    while (clock64() - start < duration) {
        for (int k = 0; k < 16; k++) {
            uint4 v;
            asm volatile("ld.global.cg.v4.u32 {%0,%1,%2,%3}, [%4];" : "=r"(v.x), "=r"(v.y), "=r"(v.z), "=r"(v.w) : "l"(stream + i));
            acc ^= v.x ^ v.y ^ v.z ^ v.w;
            i += step;
            if (i >= n16) i -= n16;
        }
        n += 16;
    }
    atomicAdd(loads, n);
    if (acc == 0x12345678u) sink[1] = acc;
}
extern "C" __global__ void alu_chain(int iters, unsigned int seed, long long* out, unsigned int* sink)
{
    unsigned int x = seed + threadIdx.x;
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        asm volatile("add.u32 %0, %0, %0;" : "+r"(x));
        asm volatile("add.u32 %0, %0, 1;" : "+r"(x));
        asm volatile("xor.b32 %0, %0, 7;" : "+r"(x));
        asm volatile("add.u32 %0, %0, %0;" : "+r"(x));
    }
    long long t1 = clock64();
    out[0] = t1 - t0;
    sink[0] = x;
}
extern "C" __global__ void stream_read(const uint4* __restrict__ a, size_t n, unsigned int* sink)
{
    uint4 acc = make_uint4(0, 0, 0, 0);
    for (size_t i = blockIdx.x * (size_t)blockDim.x + threadIdx.x; i < n; i += (size_t)gridDim.x * blockDim.x) {
        uint4 v = a[i];
        acc.x ^= v.x; acc.y ^= v.y; acc.z ^= v.z; acc.w ^= v.w;
    }
    if ((acc.x ^ acc.y ^ acc.z ^ acc.w) == 0x12345678u) sink[0] = 1;
}
"""


def chase_table(rng, n_lines: int, stride_words: int = 32):
    """The pointer-chase table: n_lines lines of stride_words words in one random cycle (each visited
    line's first word holds the next line's word index)."""
    import numpy as np
    idx = rng.permutation(n_lines) * stride_words
    nxt = np.zeros(n_lines * stride_words, np.uint32)
    nxt[idx] = np.roll(idx, -1)
    return nxt


def chase_cycles(cp, mod, kernel, n_words, stride_words, iters, rng):
    """Average cycles per dependent load over a random cyclic permutation of lines."""
    import numpy as np
    d_next = cp.asarray(chase_table(rng, max(2, n_words // stride_words), stride_words))
    out = cp.zeros(1, cp.int64)
    sink = cp.zeros(1, cp.uint32)
    fn = mod.get_function(kernel)
    fn((1,), (1,), (d_next, np.int32(iters), out, sink))
    cp.cuda.Device().synchronize()
    return float(out.get()[0]) / iters


# L2 hit latency against the chased table's size (one thread, ld.global.cg, 128-B lines in random order,
# every line walked once before the timed loads): the H100 preset's 378 cycles came from `chase_cg` over
# 16 MB, whose timed loads continue the cycle past the lines its warm pass touched, so they may include
# DRAM and TLB misses; a 64 KB table gave 291.5 (l1_latency_measured.json). The traversal working sets are
# about 6 MB (Sibenik) and 26 MB (Conference).
# (past the 50 MB L2: DRAM latency against the table's size, TLB reach included)
L2_FOOTPRINTS_KB = (64, 256, 1024, 2048, 4096, 6144, 8192, 12288, 16384, 24576, 32768, 40960, 65536, 131072, 262144)
L2_TIMED_LOADS = 8192


def l2_footprint(cp, mod, rng, repeats: int = 3) -> list:
    import numpy as np
    rows = []
    for kb in L2_FOOTPRINTS_KB:
        n_lines = kb * 1024 // 128
        d_next = cp.asarray(chase_table(rng, n_lines))
        out, sink = cp.zeros(1, cp.int64), cp.zeros(1, cp.uint32)
        fn = mod.get_function("chase_cg_warm")
        cyc = []
        for _ in range(repeats):
            fn((1,), (1,), (d_next, np.int32(n_lines), np.int32(L2_TIMED_LOADS), out, sink))
            cp.cuda.Device().synchronize()
            cyc.append(float(out.get()[0]) / L2_TIMED_LOADS)
        rows.append({"footprint_kb": kb, "lines": n_lines, "cycles_per_load": cyc,
                     "median_cycles": float(np.median(cyc))})
        print(f"{kb:8d} KB  {np.median(cyc):7.1f} cycles  {cyc}", flush=True)
        del d_next
    return rows


# L2 hit latency under load: the footprint chase (1 MB table) by one thread of block 0 while L other blocks,
# one per SM, stream 16-B ld.global.cg reads of an L2-resident 16 MB buffer (512 threads each)
LOADED_STREAM_BLOCKS = (0, 4, 16, 33, 66, 99, 131)
LOADED_TABLE_KB, LOADED_TIMED, LOADED_STREAM_MB = 1024, 2048, 16


def l2_under_load(cp, mod, rng, repeats: int = 3) -> list:
    import numpy as np
    n_lines = LOADED_TABLE_KB * 1024 // 128
    d_next = cp.asarray(chase_table(rng, n_lines))
    n16 = LOADED_STREAM_MB * 1024 * 1024 // 16
    stream = cp.arange(4 * n16, dtype=cp.uint32)
    out, loads, sink = cp.zeros(1, cp.int64), cp.zeros(1, cp.uint64), cp.zeros(2, cp.uint32)
    fn = mod.get_function("chase_under_load")
    shared = 160 * 1024  # one block per SM
    fn.max_dynamic_shared_size_bytes = shared
    clock_hz = 1980e6
    # the chase: warm walk + timed loads at ~300-600 cycles each; the streams last 3x as long
    duration = np.int64(3 * (n_lines + LOADED_TIMED) * 600)
    rows = []
    # warm the stream buffer in L2 once
    fn((1 + 131,), (512,), (d_next, np.int32(n_lines), np.int32(16), stream, np.uint32(n16), np.int64(200000), out,
                            loads, sink), shared_mem=shared)
    cp.cuda.Device().synchronize()
    for blocks in LOADED_STREAM_BLOCKS:
        cyc, bw = [], []
        for _ in range(repeats):
            loads.fill(0)
            start, stop = cp.cuda.Event(), cp.cuda.Event()
            start.record()
            fn((1 + blocks,), (512,), (d_next, np.int32(n_lines), np.int32(LOADED_TIMED), stream, np.uint32(n16),
                                       duration, out, loads, sink), shared_mem=shared)
            stop.record()
            stop.synchronize()
            cyc.append(float(out.get()[0]) / LOADED_TIMED)
            secs = duration / clock_hz
            bw.append(float(loads.get()[0]) * 16 / secs / 1e9 if blocks else 0.0)  # 16 B per thread load
        rows.append({"stream_blocks": blocks, "cycles_per_load": cyc, "median_cycles": float(np.median(cyc)),
                     "stream_gbps": float(np.median(bw))})
        print(f"{blocks:4d} streaming SMs  {np.median(cyc):7.1f} cycles per chased load  "
              f"{np.median(bw):8.0f} GB/s streamed", flush=True)
    return rows


def main() -> int:
    if "--simulate-under-load" in sys.argv:  # CPU only: the simulator's side of --l2-under-load
        i = sys.argv.index("--simulate-under-load")
        out = sys.argv[i + 1]
        res = simulate_under_load()
        with open(out + ".tmp", "w") as f:
            json.dump(res, f, indent=1)
        os.replace(out + ".tmp", out)
        return 0
    import cupy as cp
    import numpy as np

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", "."), "microbench.json"))
    ap.add_argument("--l2-footprint", action="store_true",
                    help="only the L2 hit latency against the table's size (L2_FOOTPRINTS_KB)")
    ap.add_argument("--l2-under-load", action="store_true",
                    help="only the L2 hit latency while other SMs stream from L2 (LOADED_STREAM_BLOCKS)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    mod = cp.RawModule(code=CHASE)
    props = cp.cuda.runtime.getDeviceProperties(0)
    res = {"device": props["name"].decode(), "sm_count": props["multiProcessorCount"],
           "clock_mhz": props["clockRate"] / 1000, "memory_clock_mhz": props["memoryClockRate"] / 1000,
           "memory_bus_bits": props["memoryBusWidth"], "l2_bytes": props["l2CacheSize"],
           "measured_at": time.strftime("%Y-%m-%d %H:%M:%S")}
    if args.l2_under_load:
        res |= {"table_kb": LOADED_TABLE_KB, "timed_loads": LOADED_TIMED, "stream_mb": LOADED_STREAM_MB,
                "threads_per_stream_block": 512, "l2_under_load": l2_under_load(cp, mod, rng)}
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
        return 0
    if args.l2_footprint:
        res["timed_loads"] = L2_TIMED_LOADS
        res["l2_footprint"] = l2_footprint(cp, mod, rng)
        # the preset's original measurement again, for the same card in the same run
        res["chase_cg_16mb_cycles"] = chase_cycles(cp, mod, "chase_cg", 4 * 1024 * 1024, 32, 8192, rng)
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
        return 0
    # 32 words = 128 B: one line per load
    res["l1_hit_cycles"] = chase_cycles(cp, mod, "chase", 4 * 1024, 32, 4096, rng)  # 16 KB
    res["l2_hit_cycles"] = chase_cycles(cp, mod, "chase_cg", 4 * 1024 * 1024, 32, 8192, rng)  # 16 MB, bypass L1
    # beyond L2 (50 MB): 256 MB in 128-B lines, random order (includes some TLB misses)
    res["dram_cycles"] = chase_cycles(cp, mod, "chase_cg", 64 * 1024 * 1024, 32, 8192, rng)
    out = cp.zeros(1, cp.int64)
    sink = cp.zeros(1, cp.uint32)
    iters = 100000
    mod.get_function("alu_chain")((1,), (1,), (np.int32(iters), np.uint32(1), out, sink))
    cp.cuda.Device().synchronize()
    res["alu_dependent_cycles"] = float(out.get()[0]) / (4 * iters)
    a = cp.zeros(1 << 28, dtype=cp.uint32)  # 1 GiB, read as uint4
    fn = mod.get_function("stream_read")
    n16 = a.size // 4
    grid = props["multiProcessorCount"] * 8
    fn((grid,), (512,), (a, np.uint64(n16), sink))
    cp.cuda.Device().synchronize()
    start, stop = cp.cuda.Event(), cp.cuda.Event()
    start.record()
    reps = 5
    for _ in range(reps):
        fn((grid,), (512,), (a, np.uint64(n16), sink))
    stop.record()
    stop.synchronize()
    ms = cp.cuda.get_elapsed_time(start, stop) / reps
    res["dram_read_gbps"] = a.nbytes / (ms / 1e3) / 1e9
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))
    return 0



# ---- the simulator's side of --l2-under-load (CPU: python experiments/h100_microbench.py --simulate-under-load) ----
SIM_LOADED_TABLE_KB, SIM_LOADED_TIMED, SIM_LOADED_WARM = 64, 512, 512  # the GPU: 1 MB, 2048 (flat with size)


def under_load_program(threads_per_block: int = 512):
    """The same launch as chase_under_load for the simulator: block 0's thread 0 chases (global loads,
    which the caller's config keeps out of L1, as ld.global.cg), every other block streams 16-B loads
    of an L2-resident buffer, 16 per loop trip, for `duration` of its SM's cycles."""
    from simt_sim.builder import KernelBuilder

    b = KernelBuilder("chase_under_load")
    b.declare_params("next", "warm", "iters", "stream", "n16", "duration", "out", "loads")
    b.shared(40 * 1024)  # one block per SM (the H100 / H200 presets' 64 KB of shared memory)
    block = b.s2r("ctaid")
    with b.if_(b.isetp("eq", block, 0)):
        with b.if_(b.isetp("eq", b.s2r("tid"), 0)):
            j = b.mov(0)
            t0 = b.reg()
            for phase, n in (("warm", "warm"), ("timed", "iters")):
                if phase == "timed":
                    b.s2r("clock", out=t0)
                k = b.mov(0)
                with b.while_(lambda: b.isetp("lt", k, b.param(n))):
                    with b.scope():
                        b.ld("global", b.imad(j, 4, b.param("next")), out=j)
                    b.iadd(k, 1, out=k)
            b.st("global", b.param("out"), b.isub(b.s2r("clock"), t0))
            b.st("global", b.param("out"), j, offset=4)
        b.exit()
    start = b.s2r("clock")
    mask = b.iadd(b.param("n16"), -1)  # n16 is a power of two
    i = b.and_(b.global_thread_id(), mask)
    step = b.imul(b.s2r("nctaid"), threads_per_block)
    base = b.param("stream")
    n = b.mov(0)
    acc = b.mov(0)
    vals = [b.vreg(4) for _ in range(16)]  # 16 loads in flight per thread, as nvcc allocates them
    with b.while_(lambda: b.isetp("lt", b.isub(b.s2r("clock"), start), b.param("duration"))):
        for v in vals:
            with b.scope():
                b.ld("global", b.imad(i, 16, base), width=4, out=v)
            b.and_(b.iadd(i, step), mask, out=i)
        for v in vals:  # the GPU kernel folds every loaded word into acc
            with b.scope():
                b.xor(acc, b.xor(b.xor(v[0], v[1]), b.xor(v[2], v[3])), out=acc)
        b.iadd(n, 16, out=n)
    b.atom("global", "add", b.param("loads"), n)
    b.st("global", b.param("out"), acc, offset=8, guard=b.isetp("eq", acc, 0x12345678))
    return b.build()


def simulate_under_load(preset_name: str = "H200", stream_blocks=LOADED_STREAM_BLOCKS, threads: int = 512) -> dict:
    """The loaded-L2 chase on the preset (global loads uncached in L1): cycles per chased load and the
    streamed GB/s at each number of streaming SMs."""
    import numpy as np

    import gpu_timing_correlation as G
    from simt_sim.config import preset
    from simt_sim.device import Device

    cfg = preset(preset_name).with_(l1_caches_global=False)
    rng = np.random.default_rng(0)
    n_lines = SIM_LOADED_TABLE_KB * 1024 // 128
    nxt = chase_table(rng, n_lines)
    n16 = LOADED_STREAM_MB * 1024 * 1024 // 16
    prog = under_load_program(threads)
    # the chase alone, to size the streams' duration: they outlast it at every load
    rows = []
    duration = None
    for blocks in stream_blocks:
        dev = Device(cfg)
        table, stream = dev.upload(nxt), dev.malloc(16 * n16)
        out, loads = dev.malloc(8), dev.upload(np.zeros(1, np.uint32))
        if blocks:  # the buffer L2-resident, as the GPU's warm launch leaves it
            G._warm_l2(dev, stream, 16 * n16)
        dur = duration if duration is not None else 1
        st = dev.launch(prog, 1 + blocks, threads, {"next": table, "warm": SIM_LOADED_WARM, "iters": SIM_LOADED_TIMED,
                                                    "stream": stream, "n16": n16, "duration": dur, "out": out,
                                                    "loads": loads})
        cyc = int(dev.download(out, 1)[0]) / SIM_LOADED_TIMED
        if duration is None:  # the unloaded chase: 1.5x its whole time, the loaded chase is at most 2x slower
            duration = int(3 * (SIM_LOADED_WARM + SIM_LOADED_TIMED) * cyc)
        n_loads = int(dev.download(loads, 1)[0])
        gbps = n_loads * 16 / (duration / (cfg.core_mhz * 1e6)) / 1e9 if blocks else 0.0
        rows.append({"stream_blocks": blocks, "cycles_per_load": cyc, "stream_gbps": gbps, "cycles": st.cycles})
        print(f"{blocks:4d} streaming SMs  {cyc:7.1f} cycles per chased load  {gbps:8.0f} GB/s streamed", flush=True)
    return {"preset": preset_name, "table_kb": SIM_LOADED_TABLE_KB, "timed_loads": SIM_LOADED_TIMED,
            "warm_loads": SIM_LOADED_WARM, "stream_mb": LOADED_STREAM_MB, "threads_per_stream_block": threads,
            "duration_cycles": duration, "l2_under_load": rows}


UNDER_LOAD_BEGIN, UNDER_LOAD_END = "<!-- l2-under-load:begin -->", "<!-- l2-under-load:end -->"


def under_load_markdown(gpu: dict, sim: dict) -> str:
    """The docs table of the loaded-L2 chase: GPU against the simulator per number of streaming SMs."""
    s_rows = {r["stream_blocks"]: r for r in sim["l2_under_load"]}
    out = [f"| streaming SMs | GPU cycles per chased load | {sim['preset']} preset | GPU streamed GB/s | "
           "preset |", "|---:|---:|---:|---:|---:|"]
    for r in gpu["l2_under_load"]:
        m = s_rows.get(r["stream_blocks"])
        cells = [str(r["stream_blocks"]), f"{r['median_cycles']:.1f}", f"{m['cycles_per_load']:.1f}" if m else "",
                 f"{r['stream_gbps']:.0f}", f"{m['stream_gbps']:.0f}" if m else ""]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
