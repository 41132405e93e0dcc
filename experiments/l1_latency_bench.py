"""Hardware correlation (issue 12): the latency of one global-load request as a function of how
many distinct 128-B lines (and 32-B sectors) its 32 lanes touch, from L1 and from L2, with one warp
on the GPU and with 8 / 32 / 64 warps on every SM, measured on a real GPU and simulated on the
matching preset by the same kernel.

Each lane chases its own pointer, p = table[p], through a table whose entry i holds i + STEP
(mod its size): every step moves every lane to the same offset of a line STEP_LINES further on, so
the pattern of a request (k lines, 32 / k consecutive lanes in each) is the same at every step,
and each load depends on the previous one. After a warm-up pass a barrier starts the block's warps
together and a second one ends the timed pass: cycles per load = the block's clock64 span /
iterations (the median over blocks), so a scheduler that favours old warps does not hide the
contention (requests per SM cycle = warps x iterations / span).

    python experiments/l1_latency_bench.py measure results/h100/l1_latency_measured.json   # GPU only
    python experiments/l1_latency_bench.py simulate results/h100/l1_latency_measured.json results/h100/l1_latency_simulated.json
    python experiments/l1_latency_bench.py table results/h100/l1_latency_measured.json results/h100/l1_latency_simulated.json

The GPU step needs CuPy; CI never runs it. tests/test_320_hardware_correlation.py reads the committed
JSON."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

LINE_BYTES = 128
TABLE_BYTES = 64 * 1024  # 512 lines: L1-resident on the GPU (256 KB L1 / shared) and in the H100 preset (192 KB)
STEP_LINES = 5  # odd, so a chain visits all 512 lines
LINE_STRIDE = 17  # lines between a request's groups: k <= 32 distinct lines, spread over the sets
WARP_STRIDE = 37  # lines between warps' starting points
ITERS = 1024  # per pass (a warm-up pass, then the timed one)
# (load width in bytes, distinct lines per request)
PATTERNS = [(4, 1), (4, 2), (4, 4), (4, 8), (4, 16), (4, 32), (16, 4), (16, 8), (16, 16), (16, 32)]
WARPS_PER_SM = [1, 8, 16, 32]  # one block per SM (1: a single warp on the whole GPU)
PATHS = ["l1", "l2"]  # l2: ld.global.cg on the GPU, loads not cached in L1 in the simulator

CUDA = r"""
template <int WIDTH, bool CG>
__device__ __forceinline__ unsigned step(const unsigned* __restrict__ t, unsigned p)
{
    if (WIDTH == 4) {
        unsigned v;
        if (CG) asm volatile("ld.global.cg.u32 %0, [%1];" : "=r"(v) : "l"(t + p));
        else asm volatile("ld.global.nc.u32 %0, [%1];" : "=r"(v) : "l"(t + p));
        return v;
    } else {
        unsigned a, b, c, d;  // entry p is 16 B: {next, 0, 0, 0}
        if (CG) asm volatile("ld.global.cg.v4.u32 {%0,%1,%2,%3}, [%4];" : "=r"(a), "=r"(b), "=r"(c), "=r"(d) : "l"(t + 4 * p));
        else asm volatile("ld.global.nc.v4.u32 {%0,%1,%2,%3}, [%4];" : "=r"(a), "=r"(b), "=r"(c), "=r"(d) : "l"(t + 4 * p));
        return a ^ b ^ c ^ d;
    }
}

template <int WIDTH, bool CG>
__device__ void chase(const unsigned* __restrict__ table, const unsigned* __restrict__ start, int iters,
                      long long* spans, unsigned* smids, unsigned* sink)
{
    const int tid = blockIdx.x * blockDim.x + threadIdx.x;
    unsigned p = start[tid];
    for (int i = 0; i < iters; i++) p = step<WIDTH, CG>(table, p);  // warm-up pass
    __syncthreads();  // the block's warps start the timed pass together and are timed to the last one's end
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) p = step<WIDTH, CG>(table, p);
    __syncthreads();
    long long t1 = clock64();
    if ((threadIdx.x & 31) == 0) {
        unsigned smid;
        asm volatile("mov.u32 %0, %%smid;" : "=r"(smid));
        spans[tid >> 5] = t1 - t0;
        smids[tid >> 5] = smid;
    }
    if (p == 0xffffffffu) sink[0] = p;
}
// L2 retention across launches: read a buffer with a grid-stride loop of 16-B loads (as the kernels
// read their rays); timed after an identical launch (warm) and after overwriting 256 MB (cold)
extern "C" __global__ void stream_read16(const uint4* __restrict__ a, size_t n, unsigned* sink)
{
    unsigned acc = 0;
    for (size_t i = blockIdx.x * (size_t)blockDim.x + threadIdx.x; i < n; i += (size_t)gridDim.x * blockDim.x) {
        const uint4 v = a[i];
        acc ^= v.x ^ v.y ^ v.z ^ v.w;
    }
    if (acc == 0x12345678u) sink[0] = acc;
}
extern "C" __global__ void fill(uint4* a, size_t n)
{
    for (size_t i = blockIdx.x * (size_t)blockDim.x + threadIdx.x; i < n; i += (size_t)gridDim.x * blockDim.x)
        a[i] = make_uint4(i, 1, 2, 3);
}
// The occupancy chase: W warps on every SM, each lane in one of k groups of 32 / k consecutive lanes that
// load the same 16 B (a broadcast, as coherent rays fetch one node), so a request is k lines of one sector
// each. A warp's slot on its SM comes from a per-SM counter; chain c = slot * k + group starts at line
// (smid * sm_offset + c * chain_stride) mod n_lines and steps as the table says (16-B entries, 8 per line).
extern "C" __global__ void chase_sm(const unsigned* __restrict__ table, unsigned line_mask, unsigned group_shift,
                                    unsigned sm_offset, unsigned chain_stride, int iters, unsigned* counters,
                                    long long* spans, unsigned* smids, unsigned* sink)
{
    __shared__ unsigned base;
    unsigned smid;
    asm volatile("mov.u32 %0, %%smid;" : "=r"(smid));
    if (threadIdx.x == 0) base = atomicAdd(&counters[smid], blockDim.x >> 5);
    __syncthreads();
    const unsigned k = 32u >> group_shift;
    const unsigned chain = (base + (threadIdx.x >> 5)) * k + ((threadIdx.x & 31) >> group_shift);
    unsigned p = ((smid * sm_offset + chain * chain_stride) & line_mask) * 8;
    for (int i = 0; i < iters; i++) p = step<16, false>(table, p);  // warm-up pass
    __syncthreads();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) p = step<16, false>(table, p);
    __syncthreads();
    long long t1 = clock64();
    if (threadIdx.x == 0) {
        spans[blockIdx.x] = t1 - t0;
        smids[blockIdx.x] = smid;
    }
    if (p == 0xffffffffu) sink[0] = p;
}
// The data-stage chase: the occupancy chase's L1-resident table, one chain per warp, every active lane
// loading the same entry (one line, one sector) with a 4-, 8- or 16-B load; only the lanes in lane_mask
// run the loops, so a request returns (active lanes x width) bytes from one sector.
template <int WIDTH>
__device__ __forceinline__ unsigned ld_nc(const unsigned* __restrict__ t, unsigned p)
{
    if (WIDTH == 4) {
        unsigned v;
        asm volatile("ld.global.nc.u32 %0, [%1];" : "=r"(v) : "l"(t + 4 * p));
        return v;
    } else if (WIDTH == 8) {
        unsigned a, b;
        asm volatile("ld.global.nc.v2.u32 {%0,%1}, [%2];" : "=r"(a), "=r"(b) : "l"(t + 4 * p));
        return a ^ b;
    } else {
        unsigned a, b, c, d;
        asm volatile("ld.global.nc.v4.u32 {%0,%1,%2,%3}, [%4];" : "=r"(a), "=r"(b), "=r"(c), "=r"(d) : "l"(t + 4 * p));
        return a ^ b ^ c ^ d;
    }
}
template <int WIDTH, bool WARPS = false>
__device__ void chase_data(const unsigned* __restrict__ table, unsigned lane_mask, int iters, unsigned* counters,
                           long long* spans, unsigned* smids, unsigned* sink)
{
    __shared__ unsigned base;
    unsigned smid;
    asm volatile("mov.u32 %0, %%smid;" : "=r"(smid));
    if (threadIdx.x == 0) base = atomicAdd(&counters[smid], blockDim.x >> 5);
    __syncthreads();
    const unsigned chain = base + (threadIdx.x >> 5);
    // measure-smsp-latency (WARPS): lane_mask names the block's warps that run (a warp's scheduler is
    // its number mod 4)
    const bool active = (lane_mask >> (WARPS ? threadIdx.x >> 5 : threadIdx.x & 31)) & 1u;
    unsigned p = ((smid * 37u + chain * 17u) & 127u) * 8u;
    if (active)
        for (int i = 0; i < iters; i++) p = ld_nc<WIDTH>(table, p);  // warm-up pass
    __syncthreads();
    long long t0 = clock64();
    if (active)
        for (int i = 0; i < iters; i++) p = ld_nc<WIDTH>(table, p);
    __syncthreads();
    long long t1 = clock64();
    if (threadIdx.x == 0) {
        spans[blockIdx.x] = t1 - t0;
        smids[blockIdx.x] = smid;
    }
    if (p == 0xffffffffu) sink[0] = p;
}
// The stage-overlap chase (measure-mix): two independent chains per warp through the L1-resident table,
// interleaved. Chain A is a divergent 4-B load (k groups of 32 / k consecutive lanes, one line each: k
// tag lines, one word per lane); chain B a broadcast WB-byte load (one line, WB / 4 words per lane). At
// full occupancy a request pair costs lines + words if the L1 looks up tags and returns data in one
// stage, and about max(lines, words) summed per stage if the two stages overlap. MODE 1: chain A only,
// MODE 2: chain B only.
template <int WB, int MODE>
__device__ void chase_mix(const unsigned* __restrict__ table, unsigned group_shift, int iters, unsigned* counters,
                          long long* spans, unsigned* smids, unsigned* sink)
{
    __shared__ unsigned base;
    unsigned smid;
    asm volatile("mov.u32 %0, %%smid;" : "=r"(smid));
    const unsigned shift = group_shift & 255u, expected = group_shift >> 8;
    if (threadIdx.x == 0) {
        base = atomicAdd(&counters[smid], blockDim.x >> 5);
        long long w0 = clock64(), waited = 0;
        // measure-mix-sync: every block waits for all `expected` warps of its SM (at most 10 ms), so that
        // the SM's blocks run their passes side by side
        while (expected && atomicAdd(&counters[smid], 0u) < expected && (waited = clock64() - w0) < 20000000) { }
        spans[3 * gridDim.x + blockIdx.x] = waited;
    }
    __syncthreads();
    const unsigned slot = base + (threadIdx.x >> 5);
    const unsigned k = 32u >> shift;
    const unsigned chain_a = slot * k + ((threadIdx.x & 31) >> shift);
    unsigned pa = ((smid * 37u + chain_a * 17u) & 127u) * 8u;
    unsigned pb = ((smid * 37u + slot * 17u + 64u) & 127u) * 8u;
    for (int pass = 0; pass < 2; pass++) {  // a warm-up pass, then the timed one
        __syncthreads();
        long long t0 = clock64();
        for (int i = 0; i < iters; i++) {
            if (MODE != 2) pa = ld_nc<4>(table, pa);
            if (MODE != 1) pb = ld_nc<WB>(table, pb);
        }
        __syncthreads();
        long long t1 = clock64();
        if (pass == 1 && threadIdx.x == 0) {
            spans[blockIdx.x] = t1 - t0;
            spans[gridDim.x + blockIdx.x] = t0;  // the SM's clock: the blocks of an SM compare
            spans[2 * gridDim.x + blockIdx.x] = t1;
            smids[blockIdx.x] = smid;
        }
    }
    if ((pa ^ pb) == 0xffffffffu) sink[0] = pa;
}
// The bank chase (measure-bank): chase_mix's chain A alone, its k lane groups each reading its own line
// at its own offset (group g: word (g * stride) mod 32 for a 4-B load, entry (g * stride) mod 8 for a
// 16-B one), through a table whose every word (4 B) or entry (16 B) of line L points to line next(L).
// stride 0 is chase_mix's chain A (every group at offset 0: its words share the L1's data banks).
template <int WIDTH>
__device__ void chase_bank(const unsigned* __restrict__ table, unsigned arg, int iters, unsigned* counters,
                           long long* spans, unsigned* smids, unsigned* sink)
{
    __shared__ unsigned base;
    unsigned smid;
    asm volatile("mov.u32 %0, %%smid;" : "=r"(smid));
    const unsigned shift = arg & 255u, stride = (arg >> 8) & 255u;
    if (threadIdx.x == 0) base = atomicAdd(&counters[smid], blockDim.x >> 5);
    __syncthreads();
    const unsigned slot = base + (threadIdx.x >> 5);
    const unsigned k = 32u >> shift, g = (threadIdx.x & 31) >> shift;
    const unsigned off = WIDTH == 4 ? (g * stride) & 31u : ((g * stride) & 7u) * 4u;  // in words
    const unsigned* t = table + off;
    unsigned p = ((smid * 37u + (slot * k + g) * 17u) & 127u) * 8u;
    for (int pass = 0; pass < 2; pass++) {  // a warm-up pass, then the timed one
        __syncthreads();
        long long t0 = clock64();
        for (int i = 0; i < iters; i++) p = ld_nc<WIDTH>(t, p);
        __syncthreads();
        long long t1 = clock64();
        if (pass == 1 && threadIdx.x == 0) {
            spans[blockIdx.x] = t1 - t0;
            smids[blockIdx.x] = smid;
        }
    }
    if (p == 0xffffffffu) sink[0] = p;
}
extern "C" __global__ void chase_bank4(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_bank<4>(t, g, n, c, o, s, k); }
extern "C" __global__ void chase_bank16(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_bank<16>(t, g, n, c, o, s, k); }
extern "C" __global__ void __launch_bounds__(1024, 2) chase_mix8(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_mix<8, 0>(t, g, n, c, o, s, k); }
extern "C" __global__ void __launch_bounds__(1024, 2) chase_mix16(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_mix<16, 0>(t, g, n, c, o, s, k); }
extern "C" __global__ void __launch_bounds__(1024, 2) chase_mix_a(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_mix<16, 1>(t, g, n, c, o, s, k); }
extern "C" __global__ void __launch_bounds__(1024, 2) chase_mix_b8(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_mix<8, 2>(t, g, n, c, o, s, k); }
extern "C" __global__ void __launch_bounds__(1024, 2) chase_mix_b16(const unsigned* t, unsigned g, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_mix<16, 2>(t, g, n, c, o, s, k); }
extern "C" __global__ void chase_warps4(const unsigned* t, unsigned m, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_data<4, true>(t, m, n, c, o, s, k); }
extern "C" __global__ void chase_data4(const unsigned* t, unsigned m, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_data<4>(t, m, n, c, o, s, k); }
extern "C" __global__ void chase_data8(const unsigned* t, unsigned m, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_data<8>(t, m, n, c, o, s, k); }
extern "C" __global__ void chase_data16(const unsigned* t, unsigned m, int n, unsigned* c, long long* o, unsigned* s, unsigned* k) { chase_data<16>(t, m, n, c, o, s, k); }
extern "C" __global__ void chase4_l1(const unsigned* t, const unsigned* s, int n, long long* o, unsigned* m, unsigned* k) { chase<4, false>(t, s, n, o, m, k); }
extern "C" __global__ void chase4_l2(const unsigned* t, const unsigned* s, int n, long long* o, unsigned* m, unsigned* k) { chase<4, true>(t, s, n, o, m, k); }
extern "C" __global__ void chase16_l1(const unsigned* t, const unsigned* s, int n, long long* o, unsigned* m, unsigned* k) { chase<16, false>(t, s, n, o, m, k); }
extern "C" __global__ void chase16_l2(const unsigned* t, const unsigned* s, int n, long long* o, unsigned* m, unsigned* k) { chase<16, true>(t, s, n, o, m, k); }
"""


def key(width: int, lines: int, warps: int, path: str) -> str:
    return f"w{width}_k{lines}_W{warps}_{path}"


def sectors_per_request(width: int, lines: int) -> int:
    lanes_per_line = 32 // lines
    return lines * -(-(lanes_per_line * width) // 32)


def table_words(width: int) -> np.ndarray:
    """Entry i holds i + STEP (mod entries); a 16-B entry is {next, 0, 0, 0}."""
    n = TABLE_BYTES // width
    step = STEP_LINES * (LINE_BYTES // width)
    nxt = ((np.arange(n) + step) % n).astype(np.uint32)
    if width == 4:
        return nxt
    t = np.zeros((n, 4), np.uint32)
    t[:, 0] = nxt
    return t.ravel()


def start_entries(width: int, lines: int, n_warps: int) -> np.ndarray:
    """Lane l of warp w starts at entry (line(w, l / (32/k)) * entries per line + l mod (32/k))."""
    per_line = LINE_BYTES // width
    lanes_per_line = 32 // lines
    if lanes_per_line > per_line:
        raise ValueError(f"{lines} lines of {width}-B loads: more lanes per line than a line holds")
    n_lines = TABLE_BYTES // LINE_BYTES
    lane = np.arange(32)
    w = np.arange(n_warps)[:, None]
    line = (w * WARP_STRIDE + (lane // lanes_per_line)[None, :] * LINE_STRIDE) % n_lines
    return (line * per_line + (lane % lanes_per_line)[None, :]).astype(np.uint32).ravel()


def launch_shape(warps_per_sm: int, n_sm: int) -> tuple[int, int]:
    """(blocks, threads per block): one block of `warps_per_sm` warps per SM (one block in all for 1)."""
    if warps_per_sm == 1:
        return 1, 32
    return n_sm, 32 * warps_per_sm


# ---------------------------------------------------------------------------------------- GPU side
def measure(out_path: str) -> None:
    import cupy as cp

    dev = cp.cuda.Device()
    props = cp.cuda.runtime.getDeviceProperties(dev.id)
    n_sm = props["multiProcessorCount"]
    mod = cp.RawModule(code=CUDA, options=("-std=c++17",), name_expressions=None)
    res = {"device": props["name"].decode(), "n_sm": n_sm, "clock_khz": props["clockRate"], "iters": ITERS,
           "table_bytes": TABLE_BYTES, "results": {}}
    sink = cp.zeros(1, cp.uint32)
    for width, lines in PATTERNS:
        table = cp.asarray(table_words(width))
        for warps in WARPS_PER_SM:
            blocks, threads = launch_shape(warps, n_sm)
            n_w = blocks * threads // 32
            start = cp.asarray(start_entries(width, lines, n_w))
            spans = cp.zeros(n_w, cp.int64)
            smids = cp.zeros(n_w, cp.uint32)
            for path in PATHS:
                fn = mod.get_function(f"chase{width}_{path}")
                samples = []
                for _ in range(3):
                    fn((blocks,), (threads,), (table, start, np.int32(ITERS), spans, smids, sink))
                    dev.synchronize()
                    samples.append(spans.get() / ITERS)
                cyc = np.concatenate(samples)
                per_sm = np.bincount(smids.get(), minlength=n_sm)
                r = res["results"][key(width, lines, warps, path)] = {
                    "width": width, "lines": lines, "warps_per_sm": warps, "path": path,
                    "sectors": sectors_per_request(width, lines),
                    "cycles_per_load_median": float(np.median(cyc)), "cycles_per_load_max": float(cyc.max()),
                    "cycles_per_load_min": float(cyc.min()),
                    "warps_on_sm_max": int(per_sm.max()), "warps_on_sm_min": int(per_sm[per_sm > 0].min()),
                }
                print(f"{key(width, lines, warps, path):22s} {r['cycles_per_load_median']:8.1f} cycles/load "
                      f"(sm warps {r['warps_on_sm_min']}-{r['warps_on_sm_max']})", flush=True)
    res["l2_retention"] = l2_retention(cp, mod, n_sm, sink)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


RETENTION_MB = (8, 16, 24, 32, 40, 48)


def l2_retention(cp, mod, n_sm: int, sink) -> dict:
    """GB/s of reading an S-MB buffer right after an identical read (warm) and after writing 256 MB
    elsewhere (cold): where warm equals cold, the buffer did not stay in L2 between launches."""
    rd, fill = mod.get_function("stream_read16"), mod.get_function("fill")
    scratch = cp.empty(256 << 20, cp.uint8)
    grid, block = n_sm * 8, 256
    out = {}

    def timed(buf):
        a, b = cp.cuda.Event(), cp.cuda.Event()
        a.record()
        rd((grid,), (block,), (buf, np.uint64(buf.nbytes // 16), sink))
        b.record()
        b.synchronize()
        return buf.nbytes / (cp.cuda.get_elapsed_time(a, b) / 1e3) / 1e9

    for mb in RETENTION_MB:
        buf = cp.full(mb << 18, 7, cp.uint32)
        warm, cold = [], []
        for _ in range(5):
            rd((grid,), (block,), (buf, np.uint64(buf.nbytes // 16), sink))
            warm.append(timed(buf))
            fill((grid,), (block,), (scratch, np.uint64(scratch.nbytes // 16)))
            cold.append(timed(buf))
        out[f"{mb}mb"] = {"warm_gbps": float(np.median(warm)), "cold_gbps": float(np.median(cold))}
        print(f"L2 retention {mb:3d} MB: warm {out[f'{mb}mb']['warm_gbps']:7.0f} GB/s, "
              f"cold {out[f'{mb}mb']['cold_gbps']:7.0f} GB/s", flush=True)
        del buf
    return out


# ------------------------------------------------------------- the occupancy chase (chase_sm), GPU side
# Where a full GPU spends its time per L1 miss: 16-B broadcast loads (k lines of one sector per request, as
# coherent rays fetch nodes) with W warps on every SM, from an L1-resident table ("hit") and from an
# L2-resident one that no SM's chains revisit ("miss": every timed load misses L1 and hits L2).
SM_WARPS = (1, 2, 4, 8, 16, 32, 64)  # 1: one warp on the whole GPU; 64: two 1024-thread blocks per SM
SM_LINES = (1, 2, 4)
SM_ITERS = 256  # per pass (a warm-up pass, then the timed one)
SM_TABLES = {  # name: (lines, chain stride, SM offset); "miss" steps by the SM's chain count
    "hit": (128, 17, 37),         # 16 KB: L1-resident, every line in a chain's warm-up pass (128 < its loads)
    "miss": (131072, 1, 4099),    # 16 MB: L2-resident; an SM's chains cover distinct lines (chains x 2 passes)
}


def sm_key(table: str, lines: int, warps: int) -> str:
    return f"{table}_k{lines}_W{warps}"


def sm_shape(warps: int, n_sm: int) -> tuple[int, int]:
    """(blocks, threads per block) with `warps` warps on every SM (one warp in all for 1)."""
    if warps == 1:
        return 1, 32
    if warps <= 32:
        return n_sm, 32 * warps
    if warps % 2 or warps > 64:
        raise ValueError(f"{warps} warps per SM: more than 32 run as two blocks, so an even number up to 64")
    return n_sm * 2, 16 * warps


def resident_warps(regs_per_thread: int, threads_per_block: int) -> int:
    """Warps of whole blocks that one SM holds at once (the occupancy calculator's rule,
    gpu_timing_correlation.resident_blocks): the warps whose contention a per-SM span measures."""
    import gpu_timing_correlation as G

    return G.resident_blocks(regs_per_thread, threads_per_block) * -(-threads_per_block // 32)


def sm_table_words(table: str, warps: int, lines: int) -> np.ndarray:
    """16-B entries {next, 0, 0, 0}, 8 per 128-B line; only a line's first entry is chased. Entry
    8L holds 8 next(L): "hit" next(L) = L + 5, "miss" next(L) = L + (the SM's chains), mod the lines,
    so that a "miss" chain never meets another chain of its SM within its two passes."""
    n, _, _ = SM_TABLES[table]
    step = STEP_LINES if table == "hit" else warps * lines  # "miss": the SM's chain count
    if table == "miss" and step * 2 * SM_ITERS > n:
        raise ValueError(f"{warps} warps x {lines} lines: the chains would revisit lines")
    t = np.zeros((n * 8, 4), np.uint32)
    t[::8, 0] = ((np.arange(n) + step) % n) * 8
    return t.ravel()


def sm_args(table: str, lines: int) -> dict:
    n, stride, offset = SM_TABLES[table]
    return {"line_mask": n - 1, "group_shift": (32 // lines).bit_length() - 1, "sm_offset": offset,
            "chain_stride": stride}


def measure_sm(out_path: str, repeats: int = 3) -> None:
    import cupy as cp

    dev = cp.cuda.Device()
    props = cp.cuda.runtime.getDeviceProperties(dev.id)
    n_sm = props["multiProcessorCount"]
    mod = cp.RawModule(code=CUDA, options=("-std=c++17",))
    fn, rd = mod.get_function("chase_sm"), mod.get_function("stream_read16")
    res = {"device": props["name"].decode(), "n_sm": n_sm, "clock_khz": props["clockRate"], "iters": SM_ITERS,
           "tables": {k: {"lines": v[0], "chain_stride": v[1], "sm_offset": v[2]} for k, v in SM_TABLES.items()},
           "results": {}}
    sink = cp.zeros(1, cp.uint32)
    counters = cp.zeros(n_sm + 32, cp.uint32)
    for table in SM_TABLES:
        for lines in SM_LINES:
            a = sm_args(table, lines)
            for warps in SM_WARPS:
                t = cp.asarray(sm_table_words(table, warps, lines))
                rd((n_sm * 8,), (256,), (t, np.uint64(t.nbytes // 16), sink))  # L2-resident
                blocks, threads = sm_shape(warps, n_sm)
                spans, smids = cp.zeros(blocks, cp.int64), cp.zeros(blocks, cp.uint32)
                cyc = []
                for _ in range(repeats):
                    counters.fill(0)
                    fn((blocks,), (threads,), (t, np.uint32(a["line_mask"]), np.uint32(a["group_shift"]),
                                               np.uint32(a["sm_offset"]), np.uint32(a["chain_stride"]),
                                               np.int32(SM_ITERS), counters, spans, smids, sink))
                    dev.synchronize()
                    cyc.append(spans.get() / SM_ITERS)
                    per_sm = counters.get()[:n_sm]
                cyc = np.concatenate(cyc)
                r = res["results"][sm_key(table, lines, warps)] = {
                    "table": table, "lines": lines, "warps_per_sm": warps,
                    "cycles_per_load_median": float(np.median(cyc)), "cycles_per_load_min": float(cyc.min()),
                    "cycles_per_load_max": float(cyc.max()),
                    "warps_on_sm_max": int(per_sm.max()), "warps_on_sm_min": int(per_sm[per_sm > 0].min())}
                print(f"{sm_key(table, lines, warps):14s} {r['cycles_per_load_median']:8.1f} cycles/load "
                      f"(min {r['cycles_per_load_min']:.1f} max {r['cycles_per_load_max']:.1f}; sm warps "
                      f"{r['warps_on_sm_min']}-{r['warps_on_sm_max']})", flush=True)
                del t
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


# the data-stage chase (measure-data): load width x active lanes (lane masks), 1 / 32 / 64 warps per SM
DATA_WIDTHS = (4, 8, 16)
DATA_MASKS = (0xFFFFFFFF, 0x0000FFFF, 0x000000FF, 0x0000000F, 0x00000001,  # 32 / 16 / 8 / 4 / 1 lanes, in order
              0x11111111, 0x01010101, 0x55555555)  # 8 lanes, 2 per quarter-warp; 4, 1 per quarter; 16, every other
DATA_WARPS = (1, 32, 64)


def data_key(width: int, mask: int, warps: int) -> str:
    return f"w{width}_m{mask:08x}_W{warps}"


def _hit_table_setup():
    """The device, its SM count, the compiled module, an empty results record, and the "hit" table
    made L2-resident (what measure-data and measure-mix share)."""
    import cupy as cp

    dev = cp.cuda.Device()
    props = cp.cuda.runtime.getDeviceProperties(dev.id)
    n_sm = props["multiProcessorCount"]
    mod = cp.RawModule(code=CUDA, options=("-std=c++17",))
    res = {"device": props["name"].decode(), "n_sm": n_sm, "clock_khz": props["clockRate"], "iters": SM_ITERS,
           "table": "hit", "results": {}}
    sink = cp.zeros(1, cp.uint32)
    t = cp.asarray(sm_table_words("hit", 1, 1))
    mod.get_function("stream_read16")((n_sm * 8,), (256,), (t, np.uint64(t.nbytes // 16), sink))
    return dev, n_sm, mod, res, t, sink


def _time_per_sm_chase(fn, arg: int, warps: int, n_sm: int, t, sink, repeats: int, unit: str,
                       warps_per_block: int | None = None) -> dict:
    """`repeats` launches of a per-SM chase (fn(table, arg, iters, counters, spans, smids, sink)) with
    `warps` warps on every SM (in blocks of `warps_per_block`, default sm_shape's): the median / min /
    max of the blocks' timed spans over SM_ITERS trips, as cycles_per_<unit>_*, and the warps the SMs
    got. A kernel that also stores its timed pass's start and end (chase_mix) gets `timed_overlap`: per
    SM the window all its blocks spent in their timed passes together over their median span (1: side
    by side throughout), the median over SMs and launches, and its minimum."""
    import cupy as cp

    counters = cp.zeros(n_sm + 32, cp.uint32)
    blocks, threads = sm_shape(warps, n_sm) if warps_per_block is None else (n_sm * warps // warps_per_block,
                                                                            32 * warps_per_block)
    spans, smids = cp.zeros(4 * blocks, cp.int64), cp.zeros(blocks, cp.uint32)
    cyc, overlap, waited = [], [], []
    for _ in range(repeats):
        counters.fill(0)
        spans.fill(0)
        fn((blocks,), (threads,), (t, np.uint32(arg), np.int32(SM_ITERS), counters, spans, smids, sink))
        cp.cuda.Device().synchronize()
        sp, sm = spans.get(), smids.get()
        cyc.append(sp[:blocks] / SM_ITERS)
        t0, t1 = sp[blocks:2 * blocks], sp[2 * blocks:3 * blocks]
        waited.append(sp[3 * blocks:])
        if t1.any():
            for s in np.unique(sm):
                b = sm == s
                overlap.append(max(0, t1[b].min() - t0[b].max()) / np.median(sp[:blocks][b]))
        per_sm = counters.get()[:n_sm]
    cyc = np.concatenate(cyc)
    extra = {}
    if overlap:
        extra = {"timed_overlap_median": float(np.median(overlap)), "timed_overlap_min": float(min(overlap)),
                 "barrier_wait_cycles_max": int(np.concatenate(waited).max())}
    resident = resident_warps(fn.num_regs, threads)
    if resident < warps:  # the SM ran its blocks one after another: the span is not `warps` warps' contention
        print(f"WARNING: {fn.num_regs} registers per thread hold {resident} warps per SM, not {warps}: "
              f"the record is flagged co_resident=false", flush=True)
    return {f"cycles_per_{unit}_median": float(np.median(cyc)), f"cycles_per_{unit}_min": float(cyc.min()),
            f"cycles_per_{unit}_max": float(cyc.max()),
            "warps_on_sm_max": int(per_sm.max()), "warps_on_sm_min": int(per_sm[per_sm > 0].min()),
            "regs_per_thread": int(fn.num_regs), "resident_warps": resident, "co_resident": resident >= warps,
            "blocks": blocks, "threads_per_block": threads, **extra}


def _write_json_atomic(res: dict, out_path: str) -> None:
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


LOAD_WARPS = (1, 2, 4, 8, 12, 16, 20, 24, 28, 32, 40, 48, 56, 64)


def measure_load_latency(out_path: str, repeats: int = 3) -> None:
    """chase_data with every lane on one word (a broadcast 4- or 16-B hit) at 1 ... 64 warps per SM:
    the L1 hit's latency under load, where the requests per cycle stay below the stage's one."""
    _, n_sm, mod, res, t, sink = _hit_table_setup()
    for width in (4, 16):
        fn = mod.get_function(f"chase_data{width}")
        for warps in LOAD_WARPS:
            r = res["results"][data_key(width, 0xFFFFFFFF, warps)] = {
                "width": width, "lane_mask": 0xFFFFFFFF, "active_lanes": 32, "warps_per_sm": warps,
                **_time_per_sm_chase(fn, 0xFFFFFFFF, warps, n_sm, t, sink, repeats, "load")}
            print(f"{data_key(width, 0xFFFFFFFF, warps):20s} {r['cycles_per_load_median']:8.1f} cycles/load "
                  f"({r['cycles_per_load_median'] / warps:6.2f} per warp)", flush=True)
    _write_json_atomic(res, out_path)


SMSP_MASKS = {"4 on one scheduler": 0x00001111, "8 on one": 0x11111111, "16 on two": 0x33333333,
              "24 on three": 0x77777777, "4 spread": 0x0000000F, "8 spread": 0x000000FF, "16 spread": 0x0000FFFF,
              "24 spread": 0x00FFFFFF, "32 spread": 0xFFFFFFFF}


def measure_smsp_latency(out_path: str, repeats: int = 3) -> None:
    """One block of 32 warps per SM, only the warps of a mask chasing (a broadcast 4-B hit each): whether
    the L1 hit's latency under load follows the SM's warps in flight or one scheduler's."""
    _, n_sm, mod, res, t, sink = _hit_table_setup()
    fn = mod.get_function("chase_warps4")
    for name, mask in SMSP_MASKS.items():
        r = res["results"][name] = {"warp_mask": mask, "warps": bin(mask).count("1"),
                                    **_time_per_sm_chase(fn, mask, 32, n_sm, t, sink, repeats, "load")}
        print(f"{name:20s} {r['cycles_per_load_median']:8.1f} cycles/load", flush=True)
    _write_json_atomic(res, out_path)


def measure_data(out_path: str, repeats: int = 3) -> None:
    """Cycles per dependent broadcast load (one sector) by load width and active lanes: whether the
    L1 returns a request's data at a fixed number of bytes per SM cycle, and at which lane grouping."""
    _, n_sm, mod, res, t, sink = _hit_table_setup()
    for width in DATA_WIDTHS:
        fn = mod.get_function(f"chase_data{width}")
        for mask in DATA_MASKS:
            for warps in DATA_WARPS:
                r = res["results"][data_key(width, mask, warps)] = {
                    "width": width, "lane_mask": mask, "active_lanes": bin(mask).count("1"), "warps_per_sm": warps,
                    **_time_per_sm_chase(fn, mask, warps, n_sm, t, sink, repeats, "load")}
                print(f"{data_key(width, mask, warps):20s} {r['cycles_per_load_median']:8.1f} cycles/load "
                      f"({r['cycles_per_load_median'] / warps:6.2f} per warp; sm warps "
                      f"{r['warps_on_sm_min']}-{r['warps_on_sm_max']})", flush=True)
    _write_json_atomic(res, out_path)


# the stage-overlap chase (measure-mix): a divergent 4-B chain (k lines) beside a broadcast 8- or 16-B chain
MIX_LINES = (1, 2, 4, 8, 16)
MIX_KERNELS = {"mix8": ("both", 8), "mix16": ("both", 16), "a": ("a", 16), "b8": ("b", 8), "b16": ("b", 16)}
MIX_WARPS = (1, 32, 64)


def mix_key(kernel: str, lines: int, warps: int) -> str:
    return f"{kernel}_k{lines}_W{warps}"


def measure_mix(out_path: str, repeats: int = 3) -> None:
    """Cycles per loop trip of chase_mix (one load of each chain): whether the L1's tag lookups and data
    returns of different requests overlap (two stages) or add up (one)."""
    _, n_sm, mod, res, t, sink = _hit_table_setup()
    for kernel, (mode, wb) in MIX_KERNELS.items():
        fn = mod.get_function(f"chase_mix_{kernel}" if mode != "both" else f"chase_{kernel}")
        for lines in (MIX_LINES if mode != "b" else (1,)):
            for warps in MIX_WARPS:
                r = res["results"][mix_key(kernel, lines, warps)] = {
                    "kernel": kernel, "mode": mode, "width_b": wb, "lines_a": lines if mode != "b" else 0,
                    "warps_per_sm": warps,
                    **_time_per_sm_chase(fn, (32 // lines).bit_length() - 1, warps, n_sm, t, sink, repeats, "trip")}
                print(f"{mix_key(kernel, lines, warps):16s} {r['cycles_per_trip_median']:8.1f} cycles/trip "
                      f"({r['cycles_per_trip_median'] / warps:6.2f} per warp; sm warps "
                      f"{r['warps_on_sm_min']}-{r['warps_on_sm_max']})", flush=True)
    _write_json_atomic(res, out_path)


# measure-mix-sync: the same chases with every block of an SM waiting for the others, in blocks of 1, 2
# or 32 warps (32 x 1 and 32 x 2 warps: blocks whose warps no __syncthreads keeps in step)
MIX_SYNC_SHAPES = ((32, 1), (32, 32), (64, 2), (64, 32))  # (warps per SM, warps per block)
MIX_SYNC_LINES = (1, 4, 16)


def mix_sync_key(kernel: str, lines: int, warps: int, per_block: int) -> str:
    return f"{kernel}_k{lines}_W{warps}_b{per_block}"


def measure_mix_sync(out_path: str, repeats: int = 3) -> None:
    """chase_mix with an SM-wide start (every block waits for all the SM's warps): whether the mixed
    chains' sum at 32 warps, and its drop at 64 warps in two unsynchronised blocks, are the L1's or the
    blocks' timing. Each record has the blocks' timed overlap."""
    _, n_sm, mod, res, t, sink = _hit_table_setup()
    for kernel, (mode, wb) in MIX_KERNELS.items():
        fn = mod.get_function(f"chase_mix_{kernel}" if mode != "both" else f"chase_{kernel}")
        for lines in (MIX_SYNC_LINES if mode != "b" else (1,)):
            for warps, per_block in MIX_SYNC_SHAPES:
                arg = ((32 // lines).bit_length() - 1) | (warps << 8)
                r = res["results"][mix_sync_key(kernel, lines, warps, per_block)] = {
                    "kernel": kernel, "mode": mode, "width_b": wb, "lines_a": lines if mode != "b" else 0,
                    "warps_per_sm": warps, "warps_per_block": per_block,
                    **_time_per_sm_chase(fn, arg, warps, n_sm, t, sink, repeats, "trip", per_block)}
                print(f"{mix_sync_key(kernel, lines, warps, per_block):20s} {r['cycles_per_trip_median']:8.1f} "
                      f"cycles/trip ({r['cycles_per_trip_median'] / warps:6.2f} per warp, min "
                      f"{r['cycles_per_trip_min'] / warps:6.2f}; overlap {r['timed_overlap_median']:.2f} "
                      f"min {r['timed_overlap_min']:.2f}; wait {r['barrier_wait_cycles_max']})", flush=True)
    _write_json_atomic(res, out_path)


# the bank chase (measure-bank): k divergent lines per request, their lane groups at one offset or spread
# {width: ((lines, (strides...)), ...)}: 4-B groups at word g * stride, 16-B ones at entry g * stride; with
# k lines and stride s the busiest data bank holds k / (32 / s) (4 B) or k / (8 / s) (16 B) of their words
BANK_CASES = {4: ((1, (0,)), (2, (0, 16)), (4, (0, 8)), (8, (0, 16, 8, 4)), (16, (0, 16, 8, 4, 2)),
                  (32, (0, 16, 8, 4, 2, 1))),
              16: ((2, (0, 4)), (4, (0, 2)), (8, (0, 4, 2, 1)), (16, (0, 4, 2, 1)), (32, (0, 4, 2, 1)))}
BANK_WARPS = (1, 32, 64)


def bank_key(width: int, lines: int, stride: int, warps: int) -> str:
    return f"w{width}_k{lines}_s{stride}_W{warps}"


def bank_table(width: int) -> np.ndarray:
    """The "hit" table's 512 lines with every word (4 B) or every entry's first word (16 B) of line L
    holding 8 next(L), next(L) = L + 5: a chain may read its line anywhere."""
    n = TABLE_BYTES // LINE_BYTES
    nxt = (((np.arange(n) + STEP_LINES) % n) * 8).astype(np.uint32)
    if width == 4:
        return np.repeat(nxt, LINE_BYTES // 4)
    t = np.zeros((n * 8, 4), np.uint32)
    t[:, 0] = np.repeat(nxt, 8)
    return t.ravel()


def measure_bank(out_path: str, repeats: int = 3) -> None:
    """Cycles per dependent divergent load whose k lines are read at one offset (stride 0: the same
    data banks) or at spread offsets (different banks): whether the L1 spends a cycle per distinct line
    or per conflicting bank access."""
    import cupy as cp

    _, n_sm, mod, res, _, sink = _hit_table_setup()
    res["table"] = "bank"
    for width, cases in BANK_CASES.items():
        t = cp.asarray(bank_table(width))
        mod.get_function("stream_read16")((n_sm * 8,), (256,), (t, np.uint64(t.nbytes // 16), sink))
        fn = mod.get_function(f"chase_bank{width}")
        for lines, strides in cases:
            for stride in strides:
                for warps in BANK_WARPS:
                    arg = ((32 // lines).bit_length() - 1) | (stride << 8)
                    r = res["results"][bank_key(width, lines, stride, warps)] = {
                        "width": width, "lines": lines, "stride": stride, "warps_per_sm": warps,
                        **_time_per_sm_chase(fn, arg, warps, n_sm, t, sink, repeats, "load")}
                    print(f"{bank_key(width, lines, stride, warps):16s} {r['cycles_per_load_median']:8.1f} "
                          f"cycles/load ({r['cycles_per_load_median'] / warps:6.2f} per warp)", flush=True)
    _write_json_atomic(res, out_path)


# ---------------------------------------------------------------------------------- simulator side
# nvcc (sm_90) unrolls the chase loop 16 times, with 4-step remainder code (cuobjdump -sass of the kernel)
UNROLL, REMAINDER_UNROLL = 16, 4


def _chase_passes(b, p, table, width: int, space: str, iters: int):
    """The warm-up pass, a barrier, clock, the timed pass, a barrier, clock (returns t0, t1): each pass
    as nvcc compiles the loop for sm_90, 16 loads per back-edge branch, the rest 4 per branch; per load
    one IMAD.WIDE for a 4-B entry, IMAD.SHL + IMAD.WIDE and two LOP3 for a 16-B one (here imad, or
    shl + imad and xor(xor(v0, v1), xor(v2, v3)): two dependent levels either way)."""
    if iters % REMAINDER_UNROLL:
        raise ValueError(f"iters must be a multiple of {REMAINDER_UNROLL}, got {iters}")

    def one_load():
        with b.scope():
            if width == 4:
                b.ld(space, b.imad(p, 4, table), out=p)
            else:
                v = b.ld(space, b.imad(b.shl(p, 2), 4, table), width=4)
                b.xor(b.xor(v[0], v[1]), b.xor(v[2], v[3]), out=p)

    t0 = None
    for phase in range(2):
        if phase == 1:
            b.barrier()
            t0 = b.s2r("clock")
        i = b.mov(0)
        main = iters - iters % UNROLL
        for start, bound, unroll in ((0, main, UNROLL), (main, iters, REMAINDER_UNROLL)):
            if bound == start:  # no trips
                continue
            with b.while_(lambda bound=bound: b.isetp("lt", i, bound)):
                for _ in range(unroll):
                    one_load()
                b.iadd(i, unroll, out=i)
    b.barrier()
    return t0, b.s2r("clock")


def chase_program(width: int, path: str, iters: int = ITERS):
    """The CUDA kernel in the simulator's ISA: the same per-lane chain and clock reads, and its loop
    as nvcc compiles it (_chase_passes)."""
    from simt_sim.builder import KernelBuilder

    b = KernelBuilder(f"chase{width}_{path}")
    table, start, spans = b.param("table"), b.param("start"), b.param("spans")
    space = "ro" if path == "l1" else "global"  # global loads are not cached in L1 for the l2 path (config)
    gt = b.global_thread_id()
    p = b.ld("global", b.imad(gt, 4, start))
    t0, t1 = _chase_passes(b, p, table, width, space, iters)
    lane = b.s2r("laneid")
    with b.if_(b.isetp("eq", lane, 0)):
        b.st("global", b.imad(b.shr(gt, 5), 4, spans), b.isub(t1, t0))
    return b.build()


def chase_sm_program(iters: int = SM_ITERS):
    """chase_sm in the simulator's ISA: thread 0 takes the block's warp slots from its SM's counter
    (atom.add, the old value through shared memory), each lane its group's chain, then the 16-B
    read-only chase (_chase_passes); thread 0 stores the block's timed span and SM."""
    from simt_sim.builder import KernelBuilder

    b = KernelBuilder("chase_sm")
    b.declare_params("table", "line_mask", "group_shift", "sm_offset", "chain_stride", "counters", "spans",
                     "smids")
    base_addr = b.mov(b.shared(4))
    smid, tid = b.s2r("smid"), b.s2r("tid")
    with b.if_(b.isetp("eq", tid, 0)):
        old = b.atom("global", "add", b.imad(smid, 4, b.param("counters")), b.shr(b.s2r("ntid"), 5))
        b.st("shared", base_addr, old)
    b.barrier()
    shift = b.param("group_shift")
    k = b.shr(b.mov(32), shift)
    chain = b.iadd(b.imul(b.iadd(b.ld("shared", base_addr), b.shr(tid, 5)), k), b.shr(b.and_(tid, 31), shift))
    line = b.and_(b.iadd(b.imul(smid, b.param("sm_offset")), b.imul(chain, b.param("chain_stride"))),
                  b.param("line_mask"))
    p = b.shl(line, 3)
    t0, t1 = _chase_passes(b, p, b.param("table"), 16, "ro", iters)
    with b.if_(b.isetp("eq", tid, 0)):
        block = b.s2r("ctaid")
        b.st("global", b.imad(block, 4, b.param("spans")), b.isub(t1, t0))
        b.st("global", b.imad(block, 4, b.param("smids")), smid)
    return b.build()


def _regs_for_64_warps(cfg, prog) -> int:
    """The register file that holds 64 warps of prog (two 1024-thread blocks), allocated per warp in
    `register_alloc_unit`s as the occupancy calculator does."""
    unit = cfg.register_alloc_unit
    return 64 * (-(-prog.n_regs * 32 // unit) * unit)


def simulate_sm_one(preset_name: str, table: str, lines: int, warps: int, iters: int = SM_ITERS,
                    **overrides) -> dict:
    """chase_sm on the whole simulated card (every SM, the full L2 and DRAM bandwidth), the table
    L2-resident: median cycles per dependent load over the blocks."""
    import gpu_timing_correlation as G
    from simt_sim.config import preset
    from simt_sim.device import Device

    cfg = preset(preset_name).with_(**overrides)
    # the GPU's chase_sm runs two 1024-thread blocks per SM at 64 warps (ptxas: under 32 registers); the
    # builder's program holds more, so the register file is sized for the GPU's occupancy
    prog = chase_sm_program(iters)
    cfg = cfg.with_(registers_per_sm=max(cfg.registers_per_sm, _regs_for_64_warps(cfg, prog)))
    dev = Device(cfg)
    words = sm_table_words(table, warps, lines)
    t = dev.upload(words)
    G._warm_l2(dev, t, words.nbytes)
    blocks, threads = sm_shape(warps, cfg.n_sm)
    counters = dev.upload(np.zeros(cfg.n_sm, np.uint32))
    spans, smids = dev.malloc(4 * blocks), dev.malloc(4 * blocks)
    st = dev.launch(prog, blocks, threads,
                    {"table": t, "counters": counters, "spans": spans, "smids": smids} | sm_args(table, lines))
    cyc = dev.download(spans, blocks).astype(np.int64) / iters
    per_sm = dev.download(counters, cfg.n_sm)
    return {"cycles_per_load_median": float(np.median(cyc)), "cycles_per_load_min": float(cyc.min()),
            "cycles_per_load_max": float(cyc.max()), "warps_on_sm_max": int(per_sm.max()),
            "ro_hit_rate": st.hit_rate("ro"), "cycles": int(st.cycles)}


def _ld_nc(b, p, table, width: int) -> None:
    """The CUDA ld_nc<width>: p = the read-only load of 16-B entry p (4 B: its first word; 8 / 16 B:
    the words XORed together, as the kernel folds them)."""
    with b.scope():
        addr = b.imad(b.shl(p, 2), 4, table)
        if width == 4:
            b.ld("ro", addr, out=p)
            return
        v = b.ld("ro", addr, width=width // 4)
        if width == 8:
            b.xor(v[0], v[1], out=p)
        else:
            b.xor(b.xor(v[0], v[1]), b.xor(v[2], v[3]), out=p)


def chase_data_program(width: int, iters: int = SM_ITERS):
    """chase_data in the simulator's ISA: global warp w on SM s chases line (37 s + 17 w) mod 128 of the
    "hit" table (the GPU numbers warps per SM from a counter: other lines of the same L1-resident table); only the lanes in lane_mask run the two passes (each as nvcc unrolls the loop, 16 loads per
    branch), every one loading the same entry; thread 0 stores the block's timed span."""
    from simt_sim.builder import KernelBuilder

    if iters % UNROLL:
        raise ValueError(f"iters must be a multiple of {UNROLL}, got {iters}")
    b = KernelBuilder(f"chase_data{width}")
    b.declare_params("table", "lane_mask", "spans")
    smid, tid = b.s2r("smid"), b.s2r("tid")
    warp = b.iadd(b.imul(b.s2r("ctaid"), b.shr(b.s2r("ntid"), 5)), b.shr(tid, 5))
    p = b.shl(b.and_(b.iadd(b.imul(smid, 37), b.imul(warp, 17)), 127), 3)
    active = b.isetp("ne", b.and_(b.shr(b.param("lane_mask"), b.and_(tid, 31)), 1), 0)
    table = b.param("table")
    t0 = None
    for phase in range(2):
        if phase == 1:
            b.barrier()
            t0 = b.s2r("clock")
        with b.if_(active):
            i = b.mov(0)
            with b.while_(lambda: b.isetp("lt", i, iters)):
                for _ in range(UNROLL):
                    _ld_nc(b, p, table, width)
                b.iadd(i, UNROLL, out=i)
    b.barrier()
    t1 = b.s2r("clock")
    with b.if_(b.isetp("eq", tid, 0)):
        b.st("global", b.imad(b.s2r("ctaid"), 4, b.param("spans")), b.isub(t1, t0))
    return b.build()


def simulate_data_one(preset_name: str, width: int, mask: int, warps: int, iters: int = SM_ITERS,
                      n_sm: int = 2, **overrides) -> dict:
    """chase_data on n_sm SMs of the preset with their share of L2 and DRAM bandwidth (the table is
    L1-resident after the warm-up pass), the register file sized for the GPU's two 1024-thread blocks
    per SM at 64 warps: median cycles per dependent load over the blocks."""
    cyc, _ = _run_hit_chase(preset_name, chase_data_program(width, iters), warps, n_sm, {"lane_mask": mask},
                            iters, overrides)
    return {"cycles_per_load_median": float(np.median(cyc)), "cycles_per_load_min": float(cyc.min()),
            "cycles_per_load_max": float(cyc.max())}


def _run_hit_chase(preset_name: str, prog, warps: int, n_sm: int, args: dict, iters: int, overrides: dict,
                   words: np.ndarray | None = None):
    """prog with `warps` warps on each of n_sm SMs of the preset, each with its share of L2 and DRAM
    bandwidth, the "hit" table (or `words`) L2-resident, the register file sized for the GPU's two
    1024-thread blocks per SM at 64 warps: (the blocks' timed cycles per trip, the launch's stats)."""
    import gpu_timing_correlation as G
    from simt_sim.device import Device

    cfg = sim_config(preset_name, "l1", **overrides)  # one SM with its share: n_sm of them
    cfg = cfg.with_(n_sm=n_sm, l2_bank_bytes_per_cycle=cfg.l2_bank_bytes_per_cycle * n_sm,
                    dram_bytes_per_cycle=cfg.dram_bytes_per_cycle * n_sm,
                    registers_per_sm=max(cfg.registers_per_sm, _regs_for_64_warps(cfg, prog)))
    dev = Device(cfg)
    if words is None:
        words = sm_table_words("hit", 1, 1)
    t = dev.upload(words)
    G._warm_l2(dev, t, words.nbytes)
    blocks, threads = sm_shape(warps, n_sm)
    spans = dev.malloc(4 * blocks)
    st = dev.launch(prog, blocks, threads, {"table": t, "spans": spans} | args)
    return dev.download(spans, blocks).astype(np.int64) / iters, st


def chase_mix_program(mode: str, width_b: int, iters: int = SM_ITERS):
    """chase_mix in the simulator's ISA: warp slot w (global warp number, as chase_data) on SM s; chain A
    (mode "both" or "a") is lane group g's line (37 s + 17 (w k + g)) mod 128 of the "hit" table with 4-B
    loads, chain B (mode "both" or "b") the warp's line (37 s + 17 w + 64) mod 128 with width_b-byte
    broadcasts; the two passes' loops unrolled 16 times, each trip one load of each chain."""
    from simt_sim.builder import KernelBuilder

    if iters % UNROLL:
        raise ValueError(f"iters must be a multiple of {UNROLL}, got {iters}")
    b = KernelBuilder(f"chase_mix_{mode}{width_b}")
    b.declare_params("table", "group_shift", "spans")
    smid, tid = b.s2r("smid"), b.s2r("tid")
    warp = b.iadd(b.imul(b.s2r("ctaid"), b.shr(b.s2r("ntid"), 5)), b.shr(tid, 5))
    shift = b.param("group_shift")
    chain_a = b.iadd(b.imul(warp, b.shr(b.mov(32), shift)), b.shr(b.and_(tid, 31), shift))
    pa = b.shl(b.and_(b.iadd(b.imul(smid, 37), b.imul(chain_a, 17)), 127), 3)
    pb = b.shl(b.and_(b.iadd(b.iadd(b.imul(smid, 37), b.imul(warp, 17)), 64), 127), 3)
    table = b.param("table")

    def trip():
        if mode != "b":
            _ld_nc(b, pa, table, 4)
        if mode != "a":
            _ld_nc(b, pb, table, width_b)
    _timed_block_passes(b, tid, iters, trip)
    return b.build()


def _timed_block_passes(b, tid, iters: int, trip) -> None:
    """chase_mix's and chase_bank's two passes (a warm-up, then the timed one, each after a barrier),
    their loops unrolled UNROLL times (trip() per trip), and thread 0's store of its block's timed span."""
    t0 = None
    for phase in range(2):
        b.barrier()
        if phase == 1:
            t0 = b.s2r("clock")
        i = b.mov(0)
        with b.while_(lambda: b.isetp("lt", i, iters)):
            for _ in range(UNROLL):
                trip()
            b.iadd(i, UNROLL, out=i)
    b.barrier()
    t1 = b.s2r("clock")
    with b.if_(b.isetp("eq", tid, 0)):
        b.st("global", b.imad(b.s2r("ctaid"), 4, b.param("spans")), b.isub(t1, t0))


def simulate_mix_one(preset_name: str, mode: str, width_b: int, lines: int, warps: int, iters: int = SM_ITERS,
                     n_sm: int = 2, **overrides) -> dict:
    """chase_mix on n_sm SMs of the preset with their share of L2 and DRAM bandwidth (as simulate_data_one):
    median cycles per loop trip over the blocks."""
    cyc, st = _run_hit_chase(preset_name, chase_mix_program(mode, width_b, iters), warps, n_sm,
                             {"group_shift": (32 // lines).bit_length() - 1}, iters, overrides)
    return {"cycles_per_trip_median": float(np.median(cyc)), "cycles_per_trip_min": float(cyc.min()),
            "cycles_per_trip_max": float(cyc.max()), "l1_tag_lookups": int(st.memory["l1_tag_lookups"])}


def simulate_mix(measured_path: str, out_path: str, preset_name: str | None = None, **overrides) -> None:
    """Every measured chase_mix configuration (resumes from out_path; overrides: preset fields, recorded)."""
    _simulate_each(measured_path, out_path, preset_name, lambda name, m, iters: simulate_mix_one(
        name, m["mode"], m["width_b"], max(m["lines_a"], 1), m["warps_per_sm"], iters, **overrides),
        field="cycles_per_trip_median", overrides=overrides)


def chase_bank_program(width: int, iters: int = SM_ITERS):
    """chase_bank<width> in the simulator's ISA: warp slot w (global warp number, as chase_mix_program)
    on SM s; lane group g = lane >> group_shift chases line (37 s + 17 (w k + g)) mod 128 of bank_table,
    reading it at word (g stride) mod 32 (4 B) or entry (g stride) mod 8 (16 B): the chain's entry p
    (16-B units) is loaded from table + 16 p + the group's offset; the two passes' loops unrolled 16
    times, each trip one load. The CUDA kernel's arg = shift | stride << 8 comes here as two params."""
    from simt_sim.builder import KernelBuilder

    if width not in (4, 16):
        raise ValueError(f"width must be 4 or 16, got {width}")
    if iters % UNROLL:
        raise ValueError(f"iters must be a multiple of {UNROLL}, got {iters}")
    b = KernelBuilder(f"chase_bank{width}")
    b.declare_params("table", "group_shift", "stride", "spans")
    smid, tid = b.s2r("smid"), b.s2r("tid")
    warp = b.iadd(b.imul(b.s2r("ctaid"), b.shr(b.s2r("ntid"), 5)), b.shr(tid, 5))
    shift = b.param("group_shift")
    g = b.shr(b.and_(tid, 31), shift)
    chain = b.iadd(b.imul(warp, b.shr(b.mov(32), shift)), g)
    p = b.shl(b.and_(b.iadd(b.imul(smid, 37), b.imul(chain, 17)), 127), 3)
    gs = b.imul(g, b.param("stride"))
    off_words = b.and_(gs, 31) if width == 4 else b.shl(b.and_(gs, 7), 2)
    table = b.imad(off_words, 4, b.param("table"))  # the CUDA kernel's t = table + off (bytes here)
    _timed_block_passes(b, tid, iters, lambda: _ld_nc(b, p, table, width))
    return b.build()


def simulate_bank_one(preset_name: str, width: int, lines: int, stride: int, warps: int, iters: int = SM_ITERS,
                      n_sm: int = 2, **overrides) -> dict:
    """chase_bank on n_sm SMs of the preset with their share of L2 and DRAM bandwidth (as simulate_mix_one),
    bank_table L2-resident: median cycles per dependent load (one per loop trip) over the blocks."""
    cyc, _ = _run_hit_chase(preset_name, chase_bank_program(width, iters), warps, n_sm,
                            {"group_shift": (32 // lines).bit_length() - 1, "stride": stride}, iters, overrides,
                            words=bank_table(width))
    return {"cycles_per_load_median": float(np.median(cyc)), "cycles_per_load_min": float(cyc.min()),
            "cycles_per_load_max": float(cyc.max())}


def simulate_bank(measured_path: str, out_path: str, preset_name: str | None = None, **overrides) -> None:
    """Every measured chase_bank configuration (resumes from out_path; overrides: preset fields, recorded)."""
    _simulate_each(measured_path, out_path, preset_name, lambda name, m, iters: simulate_bank_one(
        name, m["width"], m["lines"], m["stride"], m["warps_per_sm"], iters, **overrides),
        field="cycles_per_load_median", overrides=overrides)


def simulate_data(measured_path: str, out_path: str, preset_name: str | None = None) -> None:
    """Every measured chase_data configuration (resumes from out_path)."""
    _simulate_each(measured_path, out_path, preset_name, lambda name, m, iters: simulate_data_one(
        name, m["width"], m["lane_mask"], m["warps_per_sm"], iters))


def _simulate_each(measured_path: str, out_path: str, preset_name: str | None, one,
                   field: str = "cycles_per_load_median", overrides: dict | None = None) -> None:
    """one(preset, measured record, iters) for every measured configuration not yet in out_path, each
    result written as it comes (atomically: an interrupted run resumes)."""
    measured = json.loads(Path(measured_path).read_text())
    if preset_name is None:
        preset_name = "H200" if "H200" in measured["device"] else "H100"
    out = json.loads(Path(out_path).read_text()) if Path(out_path).exists() else \
        {"preset": preset_name, "iters": measured["iters"], "n_sm": measured["n_sm"], "results": {},
         **({"overrides": overrides} if overrides else {})}
    if out.get("overrides", {}) != (overrides or {}):  # resuming with other overrides would mix two models
        raise SystemExit(f"{out_path} was simulated with overrides {out.get('overrides', {})}, not {overrides or {}}")
    for k, m in measured["results"].items():
        if k in out["results"]:
            continue
        r = out["results"][k] = one(preset_name, m, measured["iters"])
        print(f"{k:20s} sim {r[field]:8.1f}  gpu {m[field]:8.1f}", flush=True)
        tmp = out_path + ".tmp"
        Path(tmp).write_text(json.dumps(out, indent=1))
        os.replace(tmp, out_path)


def table_data(measured_path: str, simulated_path: str) -> str:
    """GPU against simulated cycles per load of chase_data, per width and lane mask."""
    return _warps_table(measured_path, simulated_path, "| load | active lanes (mask) |", "|---:|---|",
                        [(f"| {w} B | {bin(mk).count('1')} (0x{mk:08x}) |", lambda n, w=w, mk=mk: data_key(w, mk, n))
                         for w in DATA_WIDTHS for mk in DATA_MASKS], DATA_WARPS)


def _per_warp_cell(rec: dict | None, field: str, warps: int) -> str:
    """A table cell: the record's cycles per warp; in parentheses where the SM did not hold the warps
    side by side (not all resident, or its blocks' timed passes one after another), "-" where absent."""
    if not rec:
        return "-"
    apart = rec.get("co_resident") is False or rec.get("timed_overlap_median", 1.0) < 0.5
    return f"({rec[field] / warps:.2f})" if apart else f"{rec[field] / warps:.2f}"


def table_mix(measured_path: str, *simulated_paths: str) -> str:
    """GPU against simulated cycles per loop trip of chase_mix, per warp, per kernel and chain A's lines:
    one simulated column per file (the one-stage and the pipelined data stage, as labelled in each)."""
    m = json.loads(Path(measured_path).read_text())
    sims = [json.loads(Path(f).read_text()) for f in simulated_paths]
    labels = ["pipelined" if x.get("overrides", {}).get("l1_data_stage_pipelined") else "one stage" for x in sims]
    out = ["| chains | A's lines | " + " | ".join(f"{w} warp{'s' if w > 1 else ''}/SM GPU | " + " | ".join(labels)
                                                for w in MIX_WARPS) + " |",
           "|---|---:|" + ("---:|" * (1 + len(sims))) * len(MIX_WARPS)]
    for kernel, (mode, wb) in MIX_KERNELS.items():
        what = {"both": f"4-B A + {wb}-B B", "a": "4-B A only", "b": f"{wb}-B B only"}[mode]
        for lines in (MIX_LINES if mode != "b" else (1,)):
            cells = []
            for w in MIX_WARPS:
                k = mix_key(kernel, lines, w)
                for rec in [m] + sims:
                    v = rec["results"].get(k)
                    cells.append(_per_warp_cell(v, "cycles_per_trip_median", w))
            out.append(f"| {what} | {lines if mode != 'b' else '-'} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def bank_words(width: int, lines: int, stride: int) -> int:
    """Words of a chase_bank request in its busiest data bank: every line's at stride 0, else the k
    lines spread over 32 / stride word (4 B) or 8 / stride entry (16 B) offsets."""
    if stride == 0:
        return lines
    return max(1, lines * stride // (32 if width == 4 else 8))


def table_bank(measured_path: str, *simulated_paths: str) -> str:
    """GPU against simulated cycles per load of chase_bank, per warp, per width, lines and stride (with
    the busiest bank's words d): one simulated column per file ("banks" with l1_bank_conflicts, else
    "lines"). The 1-warp runs miss in L1 on the GPU and are left out."""
    m = json.loads(Path(measured_path).read_text())
    sims = [json.loads(Path(f).read_text()) for f in simulated_paths]
    labels = ["banks" if x.get("overrides", {}).get("l1_bank_conflicts") else "lines" for x in sims]
    warps = [w for w in BANK_WARPS if w > 1]
    out = ["| load | lines | stride | d | " + " | ".join(f"{w} warps/SM GPU | " + " | ".join(labels)
                                                       for w in warps) + " |",
           "|---:|---:|---:|---:|" + ("---:|" * (1 + len(sims))) * len(warps)]
    for width, cases in BANK_CASES.items():
        for lines, strides in cases:
            for stride in strides:
                cells = []
                for w in warps:
                    k = bank_key(width, lines, stride, w)
                    for rec in [m] + sims:
                        v = rec["results"].get(k)
                        cells.append(_per_warp_cell(v, "cycles_per_load_median", w))
                out.append(f"| {width} B | {lines} | {stride} | {bank_words(width, lines, stride)} | "
                           + " | ".join(cells) + " |")
    return "\n".join(out)


def _warps_table(measured_path: str, simulated_path: str, head: str, rule: str, rows: list, warps,
                 field: str = "cycles_per_load_median") -> str:
    """One row per (label, key(warps)), a GPU and a simulated cycles-per-load column per warp count."""
    m = json.loads(Path(measured_path).read_text())
    s = json.loads(Path(simulated_path).read_text())
    out = [head + " " + " | ".join(f"{w} warp{'s' if w > 1 else ''}/SM GPU | sim" for w in warps) + " |",
           rule + "---:|---:|" * len(warps)]
    for label, k in rows:
        cells = []
        for w in warps:
            g, v = m["results"].get(k(w)), s["results"].get(k(w))
            cells += [f"{g[field]:.1f}" if g else "-", f"{v[field]:.1f}" if v else "-"]
        out.append(label + " " + " | ".join(cells) + " |")
    return "\n".join(out)


def sim_config(preset_name: str, path: str, **overrides):
    """One SM of the preset with its share (1 / n_sm) of L2 and DRAM bandwidth, as in the
    full-occupancy comparison (every SM of the GPU runs the same load at once)."""
    from simt_sim.config import preset

    cfg = preset(preset_name).with_(**overrides)
    f = 1.0 / cfg.n_sm
    cfg = cfg.with_(n_sm=1, l2_bank_bytes_per_cycle=cfg.l2_bank_bytes_per_cycle * f,
                    dram_bytes_per_cycle=cfg.dram_bytes_per_cycle * f)
    if path == "l2":
        cfg = cfg.with_(l1_caches_global=False)
    return cfg


def simulate_one(preset_name: str, width: int, lines: int, warps: int, path: str, iters: int = ITERS,
                 **overrides) -> float:
    """Median cycles per dependent load over the warps of one simulated SM (overrides: preset
    fields, e.g. policy="lrr")."""
    from simt_sim.device import Device

    dev = Device(sim_config(preset_name, path, **overrides))
    threads, blocks = 32 * warps, 1
    t = dev.upload(table_words(width))
    s = dev.upload(start_entries(width, lines, warps))
    spans = dev.malloc(4 * warps)
    dev.launch(chase_program(width, path, iters), blocks, threads, {"table": t, "start": s, "spans": spans})
    return float(np.median(dev.download(spans, warps).astype(np.int64))) / iters


def simulate(measured_path: str, out_path: str, preset_name: str | None = None) -> None:
    measured = json.loads(Path(measured_path).read_text())
    if preset_name is None:
        preset_name = "H200" if "H200" in measured["device"] else "H100"
    out = {"preset": preset_name, "iters": measured["iters"], "results": {}}
    for k, m in measured["results"].items():
        c = simulate_one(preset_name, m["width"], m["lines"], m["warps_per_sm"], m["path"], measured["iters"])
        out["results"][k] = {"cycles_per_load_median": c}
        print(f"{k:22s} sim {c:8.1f}  gpu {m['cycles_per_load_median']:8.1f}", flush=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(out, indent=1))
    os.replace(tmp, out_path)


def simulate_sm(measured_path: str, out_path: str, preset_name: str | None = None) -> None:
    """Every measured chase_sm configuration on the whole simulated card (resumes from out_path)."""
    _simulate_each(measured_path, out_path, preset_name, lambda name, m, iters: simulate_sm_one(
        name, m["table"], m["lines"], m["warps_per_sm"], iters))


def table_sm(measured_path: str, simulated_path: str) -> str:
    """GPU against simulated cycles per load of chase_sm, per table, lines per request and warps per SM."""
    return _warps_table(measured_path, simulated_path, "| table | lines |", "|---|---:|",
                        [(f"| {t} | {k} |", lambda n, t=t, k=k: sm_key(t, k, n)) for t in SM_TABLES for k in SM_LINES],
                        SM_WARPS)


DATA_DOC = ("<!-- l1-data:begin -->", "<!-- l1-data:end -->")
SM_DOC = ("<!-- l1-occupancy:begin -->", "<!-- l1-occupancy:end -->")
MIX_DOC = ("<!-- l1-mix:begin -->", "<!-- l1-mix:end -->")
BANK_DOC = ("<!-- l1-bank:begin -->", "<!-- l1-bank:end -->")
RESULTS = Path(__file__).resolve().parents[1] / "results" / "h100"
DATA_FILES = (RESULTS / "l1_data_measured_h200.json", RESULTS / "l1_data_simulated_h200.json")
SM_FILES = (RESULTS / "l1_occupancy_measured_h200.json", RESULTS / "l1_occupancy_simulated_h200.json")
MIX_FILES = (RESULTS / "l1_mix_measured_h200.json", RESULTS / "l1_mix_simulated_h200.json",
             RESULTS / "l1_mix_simulated_pipelined_h200.json")
BANK_FILES = (RESULTS / "l1_bank_measured_h200.json", RESULTS / "l1_bank_simulated_h200.json",
              RESULTS / "l1_bank_simulated_banks_h200.json")


def write_docs() -> None:
    """The data-stage, occupancy-chase and mixed-chase tables of docs/hardware_correlation.md, from the
    committed JSON."""
    import gpu_timing_correlation as G

    doc = RESULTS.parents[1] / "docs" / "hardware_correlation.md"
    G.write_doc_block(doc, *DATA_DOC, table_data(*DATA_FILES))
    G.write_doc_block(doc, *SM_DOC, table_sm(*SM_FILES))
    G.write_doc_block(doc, *MIX_DOC, table_mix(*MIX_FILES))
    G.write_doc_block(doc, *BANK_DOC, table_bank(*BANK_FILES))
    print(f"rewrote {doc}")


def table(measured_path: str, simulated_path: str) -> str:
    m = json.loads(Path(measured_path).read_text())
    s = json.loads(Path(simulated_path).read_text())
    rows = ["| path | load | lines | sectors | " + " | ".join(f"{w} warp{'s' if w > 1 else ''}/SM GPU | sim"
                                                          for w in WARPS_PER_SM) + " |",
            "|---|---:|---:|---:|" + "---:|---:|" * len(WARPS_PER_SM)]
    for path in PATHS:
        for width, lines in PATTERNS:
            cells = []
            for w in WARPS_PER_SM:
                k = key(width, lines, w, path)
                g, v = m["results"].get(k), s["results"].get(k)
                cells.append(f"{g['cycles_per_load_median']:.1f}" if g else "-")
                cells.append(f"{v['cycles_per_load_median']:.1f}" if v else "-")
            rows.append(f"| {path.upper()} | {width} B | {lines} | {sectors_per_request(width, lines)} | "
                        + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    measures = {"measure": measure, "measure-sm": measure_sm, "measure-data": measure_data,
                "measure-smsp-latency": measure_smsp_latency, "measure-load-latency": measure_load_latency,
                "measure-bank": measure_bank, "measure-mix-sync": measure_mix_sync, "measure-mix": measure_mix}
    for name in measures:  # the device-side runs: each writes one JSON file
        sub.add_parser(name).add_argument("out")
    for name in ("simulate-sm", "table-sm", "simulate-data", "table-data", "simulate-mix"):
        p = sub.add_parser(name)
        p.add_argument("measured")
        p.add_argument("out" if name.startswith("simulate") else "simulated")
        if name.startswith("simulate"):
            p.add_argument("--preset")
    sub.choices["simulate-mix"].add_argument("--pipelined", action="store_true",
                                             help="with l1_data_stage_pipelined (recorded in the file)")
    p = sub.add_parser("simulate-bank")
    p.add_argument("measured")
    p.add_argument("out")
    p.add_argument("--preset")
    p.add_argument("--banks", action="store_true", help="with l1_bank_conflicts (recorded in the file)")
    for name in ("table-mix", "table-bank"):  # one simulated column per file
        p = sub.add_parser(name)
        p.add_argument("measured")
        p.add_argument("simulated", nargs="+")
    p = sub.add_parser("simulate")
    p.add_argument("measured")
    p.add_argument("out")
    p.add_argument("--preset")
    p = sub.add_parser("table")
    p.add_argument("measured")
    p.add_argument("simulated")
    sub.add_parser("docs", help="rewrite the data-stage and occupancy tables of docs/hardware_correlation.md")
    a = ap.parse_args(argv)
    if a.cmd in measures:
        measures[a.cmd](a.out)
    elif a.cmd == "simulate-sm":
        simulate_sm(a.measured, a.out, a.preset)
    elif a.cmd == "table-sm":
        print(table_sm(a.measured, a.simulated))
    elif a.cmd == "simulate-data":
        simulate_data(a.measured, a.out, a.preset)
    elif a.cmd == "table-data":
        print(table_data(a.measured, a.simulated))
    elif a.cmd == "simulate-mix":
        simulate_mix(a.measured, a.out, a.preset, **({"l1_data_stage_pipelined": True} if a.pipelined else {}))
    elif a.cmd == "table-mix":
        print(table_mix(a.measured, *a.simulated))
    elif a.cmd == "simulate-bank":
        simulate_bank(a.measured, a.out, a.preset, **({"l1_bank_conflicts": True} if a.banks else {}))
    elif a.cmd == "table-bank":
        print(table_bank(a.measured, *a.simulated))
    elif a.cmd == "simulate":
        simulate(a.measured, a.out, a.preset)
    elif a.cmd == "docs":
        write_docs()
    else:
        print(table(a.measured, a.simulated))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
