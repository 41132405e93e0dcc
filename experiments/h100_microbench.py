"""Hardware correlation (GPU only): pointer-chase latencies (L1 hit, L2 hit, DRAM), dependent
ALU latency and DRAM bandwidth measured on a real GPU with CuPy, for comparison with the H100
preset. Writes JSON; the committed results live in results/h100/microbench_<gpu>.json and are read by
tests on the CPU (tests/test_320_h100_correlation.py). CI never runs this script.

    python experiments/h100_microbench.py --out results/h100/microbench_h100.json
"""
from __future__ import annotations

import argparse
import json
import os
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
extern "C" __global__ void chase_cg(const unsigned int* __restrict__ next, int iters, long long* out, unsigned int* sink)
{
    unsigned int j = 0;
    for (int i = 0; i < iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    long long t1 = clock64();
    out[0] = t1 - t0;
    sink[0] = j;
}
extern "C" __global__ void chase_cg_warm(const unsigned int* __restrict__ next, int warm_iters, int iters,
                                         long long* out, unsigned int* sink)
{
    // warm_iters dependent loads walk the whole cycle once (every line of the table is in L2), then
    // iters more are timed from where the walk ended
    unsigned int j = 0;
    for (int i = 0; i < warm_iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
    long long t1 = clock64();
    out[0] = t1 - t0;
    sink[0] = j;
}
extern "C" __global__ void chase_under_load(const unsigned int* __restrict__ next, int warm_iters, int iters,
                                            const uint4* __restrict__ stream, unsigned int n16, long long duration,
                                            long long* out, unsigned long long* loads, unsigned int* sink)
{
    // block 0, thread 0: the footprint chase (ld.global.cg through an L2-resident table); every other block
    // (one per SM: the launch asks for most of the SM's shared memory) streams ld.global.cg 16-B reads of an
    // L2-resident buffer for `duration` of its SM's cycles, which outlasts the chase
    extern __shared__ unsigned int pad[];
    if (blockIdx.x == 0) {
        if (threadIdx.x != 0) return;
        unsigned int j = 0;
        for (int i = 0; i < warm_iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
        long long t0 = clock64();
        for (int i = 0; i < iters; i++) { unsigned int v; asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(next + j)); j = v; }
        long long t1 = clock64();
        out[0] = t1 - t0;
        sink[0] = j + pad[0];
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


def chase_cycles(cp, mod, kernel, n_words, stride_words, iters, rng):
    """Average cycles per dependent load over a random cyclic permutation of lines."""
    import numpy as np
    n_lines = max(2, n_words // stride_words)
    order = rng.permutation(n_lines)
    nxt = np.zeros(n_lines * stride_words, np.uint32)
    idx = order * stride_words
    nxt[idx] = np.roll(idx, -1)
    d_next = cp.asarray(nxt)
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
        order = rng.permutation(n_lines)
        nxt = np.zeros(n_lines * 32, np.uint32)
        idx = order * 32
        nxt[idx] = np.roll(idx, -1)
        d_next = cp.asarray(nxt)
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
    order = rng.permutation(n_lines)
    nxt = np.zeros(n_lines * 32, np.uint32)
    idx = order * 32
    nxt[idx] = np.roll(idx, -1)
    d_next = cp.asarray(nxt)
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


if __name__ == "__main__":
    raise SystemExit(main())
