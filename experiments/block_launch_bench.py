"""Hardware correlation (issue 12): how fast a real GPU starts blocks, at kernel start and when a
block slot frees, measured with blocks that spin for a fixed number of SM cycles.

The traversal kernels launch 64-thread blocks, 24 resident per SM, about four waves per launch:
any time the GPU spends between one block's exit and the next block's start on the same slot is
lost issue time the simulator, which starts the next block the cycle after, does not charge.
Each block of this benchmark (64 threads) waits at a barrier, reads the SM's clock64 and
%globaltimer, spins for SPIN cycles, waits at a second barrier and reads them again; residency
is set to R blocks per SM with dynamic shared memory (228 KB per SM, 1 KB reserved per block).
Per SM, the k-th block that starts after the first wave is paired with the k-th block exit
(both sorted): `refill gap` = its start minus that exit, in SM cycles. `first wave spread` is,
per SM, the last minus the first start of its first R blocks; `launch overhead` is the CUDA-event
time of the launch minus the longest per-SM span (first start to last exit), in microseconds.

    python experiments/block_launch_bench.py measure results/h100/block_launch_measured.json   # GPU only

The GPU step needs CuPy; CI never runs it (tests read the committed JSON)."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

THREADS = 64
WAVES = 8
SPINS = (2000, 20000, 100000)  # SM cycles per block
RESIDENT = (8, 24, 32)  # blocks per SM
SHARED_PER_SM = 228 * 1024
RESERVED_PER_BLOCK = 1024

CUDA = r"""
extern "C" __global__ void spin(long long cycles, long long* c_start, long long* c_end,
                                unsigned long long* g_start, unsigned long long* g_end, unsigned* smid)
{
    extern __shared__ int pad[];
    __syncthreads();
    long long c0 = clock64();
    unsigned long long t0;
    asm volatile("mov.u64 %0, %%globaltimer;" : "=l"(t0));
    while (clock64() - c0 < cycles) { }
    __syncthreads();
    if (threadIdx.x == 0) {
        long long c1 = clock64();
        unsigned long long t1;
        asm volatile("mov.u64 %0, %%globaltimer;" : "=l"(t1));
        unsigned s;
        asm volatile("mov.u32 %0, %%smid;" : "=r"(s));
        c_start[blockIdx.x] = c0; c_end[blockIdx.x] = c1; g_start[blockIdx.x] = t0; g_end[blockIdx.x] = t1;
        smid[blockIdx.x] = s;
        pad[0] = s;  // the shared allocation stays
    }
}
// the kernel boundary (measure-boundary): a one-block spin to queue behind, and a kernel whose blocks
// exit at once
extern "C" __global__ void spin_one(long long cycles)
{
    long long c0 = clock64();
    while (clock64() - c0 < cycles) { }
}
extern "C" __global__ void exit_at_once(int* sink)
{
    if (sink[0] == 12345) sink[1] = threadIdx.x;  // never true: a load, no store
}
"""
BOUNDARY_GRIDS = (1, 132, 1584, 12288)  # blocks of THREADS threads: one, one per SM, 12 per SM, a traversal launch
BOUNDARY_COUNTS = (1, 2, 4, 8, 16, 32)  # back-to-back launches
BOUNDARY_SPIN = 400_000  # SM cycles (~200 us at 1980 MHz): covers the host's launch of 32 kernels


def analyse(c_start, c_end, g_start, g_end, smid, resident: int, event_ms: float) -> dict:
    gaps, spreads, spans_cycles, spans_ns, per_sm_blocks = [], [], [], [], []
    for s in np.unique(smid):
        sel = smid == s
        st, en = np.sort(c_start[sel]), np.sort(c_end[sel])
        per_sm_blocks.append(int(sel.sum()))
        first = st[:resident]
        spreads.append(int(first[-1] - first[0]))
        later = st[resident:]
        gaps.extend((later - en[:len(later)]).tolist())
        spans_cycles.append(int(en[-1] - st[0]))
        spans_ns.append(int(g_end[sel].max() - g_start[sel].min()))
    gaps = np.asarray(gaps, np.int64)
    clock_ghz = float(np.median(np.asarray(spans_cycles) / np.maximum(1, np.asarray(spans_ns))))
    return {"refill_gap_cycles_median": float(np.median(gaps)) if len(gaps) else None,
            "refill_gap_cycles_p10": float(np.percentile(gaps, 10)) if len(gaps) else None,
            "refill_gap_cycles_p90": float(np.percentile(gaps, 90)) if len(gaps) else None,
            "first_wave_spread_cycles_median": float(np.median(spreads)),
            "first_wave_spread_cycles_max": float(np.max(spreads)),
            "sm_span_cycles_max": int(max(spans_cycles)), "sm_span_cycles_median": float(np.median(spans_cycles)),
            "sms_used": int(len(per_sm_blocks)), "blocks_per_sm_min": int(min(per_sm_blocks)),
            "blocks_per_sm_max": int(max(per_sm_blocks)), "clock_ghz": clock_ghz,
            "event_us": event_ms * 1e3,
            "launch_overhead_us": event_ms * 1e3 - max(spans_ns) / 1e3,
            "last_first_start_us": float((max(int(g_start[smid == s].min()) for s in np.unique(smid)) - g_start.min()) / 1e3)}


def measure(out_path: str) -> None:
    import cupy as cp

    props = cp.cuda.runtime.getDeviceProperties(0)
    n_sm = props["multiProcessorCount"]
    kern = cp.RawKernel(CUDA, "spin")
    kern.max_dynamic_shared_size_bytes = SHARED_PER_SM - RESERVED_PER_BLOCK
    res = {"device": props["name"].decode(), "n_sm": n_sm, "clock_khz": props["clockRate"], "threads": THREADS,
           "waves": WAVES, "results": {}}
    for resident in RESIDENT:
        smem = SHARED_PER_SM // resident - RESERVED_PER_BLOCK
        grid = n_sm * resident * WAVES
        bufs = [cp.zeros(grid, cp.int64), cp.zeros(grid, cp.int64), cp.zeros(grid, cp.uint64),
                cp.zeros(grid, cp.uint64), cp.zeros(grid, cp.uint32)]
        for spin in SPINS:
            recs = []
            for rep in range(4):  # the first launch warms up; the median of the other three
                a, b = cp.cuda.Event(), cp.cuda.Event()
                a.record()
                kern((grid,), (THREADS,), (np.int64(spin), *bufs), shared_mem=smem)
                b.record()
                b.synchronize()
                if rep:
                    ms = cp.cuda.get_elapsed_time(a, b)
                    recs.append(analyse(*(x.get() for x in bufs), resident, ms))
            keys = recs[0].keys()
            r = {k: (float(np.median([x[k] for x in recs])) if recs[0][k] is not None else None) for k in keys}
            r |= {"resident": resident, "spin_cycles": spin, "grid": grid, "shared_bytes": smem}
            res["results"][f"R{resident}_spin{spin}"] = r
            print(f"R {resident:2d} spin {spin:6d}: refill gap {r['refill_gap_cycles_median']} cycles "
                  f"(p10 {r['refill_gap_cycles_p10']}, p90 {r['refill_gap_cycles_p90']}), first wave spread "
                  f"{r['first_wave_spread_cycles_median']} cycles, blocks/SM {r['blocks_per_sm_min']}-"
                  f"{r['blocks_per_sm_max']}, launch overhead {r['launch_overhead_us']:.2f} us, "
                  f"last SM's first start {r['last_first_start_us']:.2f} us", flush=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


def measure_boundary(out_path: str, repeats: int = 7) -> None:
    """The GPU's cost of a kernel boundary: n back-to-back launches of a kernel whose blocks exit at
    once, queued in one stream behind a one-block spin so that the host's launch latency is hidden;
    the event span after the spin over n (median of repeats) and its slope by least squares, per grid."""
    import cupy as cp

    props = cp.cuda.runtime.getDeviceProperties(0)
    mod = cp.RawModule(code=CUDA)
    spin, empty = mod.get_function("spin_one"), mod.get_function("exit_at_once")
    sink = cp.zeros(2, cp.int32)
    res = {"device": props["name"].decode(), "n_sm": props["multiProcessorCount"], "clock_khz": props["clockRate"],
           "threads": THREADS, "spin_cycles": BOUNDARY_SPIN, "repeats": repeats, "results": {}}
    for grid in BOUNDARY_GRIDS:
        spans = {}
        for n in BOUNDARY_COUNTS:
            ms = []
            for rep in range(repeats + 1):  # the first warms up
                a, b = cp.cuda.Event(), cp.cuda.Event()
                spin((1,), (32,), (np.int64(BOUNDARY_SPIN),))
                a.record()
                for _ in range(n):
                    empty((grid,), (THREADS,), (sink,))
                b.record()
                b.synchronize()
                if rep:
                    ms.append(cp.cuda.get_elapsed_time(a, b))
            spans[n] = float(np.median(ms)) * 1e3
        x = np.array(BOUNDARY_COUNTS, float)
        y = np.array([spans[n] for n in BOUNDARY_COUNTS])
        slope, intercept = np.polyfit(x, y, 1)
        res["results"][f"grid{grid}"] = {"grid": grid, "span_us": {str(n): v for n, v in spans.items()},
                                         "us_per_launch": float(slope), "intercept_us": float(intercept)}
        print(f"grid {grid:6d}: {slope:.3f} us per launch (intercept {intercept:.3f} us); spans "
              + ", ".join(f"{n}: {v:.2f}" for n, v in spans.items()), flush=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


# ---------------------------------------------------------------------------------- simulator side
def spin_program(shared_bytes: int):
    """The CUDA kernel in the simulator's ISA: barrier, clock, spin, barrier, clock; lane 0 of warp
    0 stores its block's start, end and SM (shared_bytes only sets the residency)."""
    from simt_sim.builder import KernelBuilder

    b = KernelBuilder("spin")
    cycles, c_start, c_end, smid_out = b.param("cycles"), b.param("c_start"), b.param("c_end"), b.param("smid")
    if shared_bytes:
        b.shared(shared_bytes)
    b.barrier()
    c0 = b.s2r("clock")
    with b.while_(lambda: b.isetp("lt", b.isub(b.s2r("clock"), c0), cycles)):
        pass
    b.barrier()
    c1 = b.s2r("clock")
    with b.if_(b.isetp("eq", b.s2r("tid"), 0)):
        cta = b.s2r("ctaid")
        b.st("global", b.imad(cta, 4, c_start), c0)
        b.st("global", b.imad(cta, 4, c_end), c1)
        b.st("global", b.imad(cta, 4, smid_out), b.s2r("smid"))
    return b.build()


def simulate_one(preset_name: str, resident: int, spin: int, n_sm: int = 4, **overrides) -> dict:
    """The benchmark on n_sm SMs of the preset (overrides: preset fields): the same analysis, from
    the simulator's clock (no %globaltimer: its times are the clock's)."""
    from simt_sim.config import preset
    from simt_sim.device import Device

    cfg = preset(preset_name).with_(n_sm=n_sm, **overrides)
    per_block = cfg.shared_per_sm // resident
    shared = per_block - cfg.shared_alloc_unit if per_block > cfg.shared_alloc_unit else 0
    prog = spin_program(shared)
    grid = n_sm * resident * WAVES
    dev = Device(cfg)
    bufs = [dev.malloc(4 * grid) for _ in range(3)]
    st = dev.launch(prog, grid, THREADS, {"cycles": spin, "c_start": bufs[0], "c_end": bufs[1], "smid": bufs[2]})
    c_start, c_end = (dev.download(x, grid, np.uint32).astype(np.int64) for x in bufs[:2])
    smid = dev.download(bufs[2], grid, np.uint32)
    ms = st.cycles / (cfg.core_mhz * 1e3)
    to_ns = 1e3 / cfg.core_mhz  # the simulated clock stands in for %globaltimer
    r = analyse(c_start, c_end, np.round(c_start * to_ns).astype(np.int64), np.round(c_end * to_ns).astype(np.int64),
                smid, resident, ms)
    r |= {"resident_simulated": st.occupancy["blocks_per_sm"], "cycles": st.cycles}
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("measure")
    p.add_argument("out")
    p = sub.add_parser("measure-boundary", help="the cost of a kernel boundary, back-to-back launches queued")
    p.add_argument("out")
    a = ap.parse_args(argv)
    if a.cmd == "measure":
        measure(a.out)
    elif a.cmd == "measure-boundary":
        measure_boundary(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
