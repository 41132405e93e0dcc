"""Speed against occupancy, GPU and simulator (issue 12): where the primary-ray error starts.

At full occupancy the H100 preset simulates primary rays 15-34% faster than the H100 runs them;
at 5% occupancy (experiments/gpu_simt_correlation.py, 12K rays) it was 20% slower. This sweep
runs the persistent kernel (the while-while loop with rays from a global counter) with exactly k
resident 64-thread blocks per SM, k = 1, 2, 4, 8, 16, 32, on both sides: on the GPU the grid is
132 x k blocks (each SM receives k; the kernel's registers allow 32), on the simulated whole card
the register file admits exactly k blocks and the grid is the same. The ratio of the two speeds
against k shows whether the model's error is one of latency (low k, few warps to hide it) or of
throughput (high k).

    python experiments/occupancy_sweep.py measure DATA OUT --cubin CUBIN     # device (after pack; DATA as measure's)
    python experiments/occupancy_sweep.py simulate MEASURED OUT [--jobs 2] [--only KEY..]  # CPU, resumes
    python experiments/occupancy_sweep.py report MEASURED SIMULATED
    python experiments/occupancy_sweep.py measure-single DATA OUT / simulate-single MEASURED OUT  # one warp, one block
    python experiments/occupancy_sweep.py measure-latency OUT                 # dependent-issue chains (device)
    python experiments/occupancy_sweep.py measure-loop OUT / simulate-loop OUT  # a loop, a taken branch per iteration
    python experiments/occupancy_sweep.py parse-single-profile DIR MEASURED  # gpu_single_warp_profile.sh's ncu output
    python experiments/occupancy_sweep.py ldc-whatif MEASURED SIMULATED  # the port's in-loop LDC, as a program what-if
    python experiments/occupancy_sweep.py calibrate-branches MEASURED SIMULATED  # fit the branch knobs, then try
                        # them on the whole card at 2 and 32 blocks per SM (a what-if; no preset changes)
    python experiments/occupancy_sweep.py lone-warp-regions MEASURED TGZ OUT [--port-triangle-test]  # one warp
                        # per SASS instruction (gpu_single_warp_profile.sh's ncu source pages) against per-instruction
                        # simulated cycles (lone_warp_regions.json was made with --port-triangle-test)
    python experiments/occupancy_sweep.py port-schedule-whatif MEASURED LONE OUT     # the port's step order and
    python experiments/occupancy_sweep.py port-schedule-full MEASURED OUT [--jobs 2]  # three measured costs: one
    python experiments/occupancy_sweep.py port-schedule-correlation TIMING_MEASURED TIMING_NCU OUT [--jobs N]
                        # warp, the occupancy sweep's whole card, the full-occupancy comparison (resumes)
    python experiments/occupancy_sweep.py port-schedule-docs DOC WHATIF TIMING_SIMULATED  # the docs block

Committed: results/h100/occupancy_measured.json; the diagnosis on the study's step order and the presets
without the measured costs: occupancy_simulated_study_step.json (test_345-350),
lone_warp_regions_study_step.json (test_351-354), port_schedule_whatif.json (test_355-359); the adopted
model (the port's step order, depth_first's port_schedule, and the presets' costs; the defaults here now):
occupancy_simulated.json (test_362; with the L2 latency of 378, before the footprint chase), and, with the
port's triangle test and the L2 latency of 284 (`simulate ... --port-triangle-test`), lone_warp_regions.json
(test_353, test_360) and occupancy_simulated_l2_284.json (test_365).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.gpu_timing_correlation import (BLOCK, GPU, HEIGHT, WIDTH, _prepare_data, _relabel_memory,  # noqa: E402
                                                 digest, doc_block, hit_check, kernel_time_speed, key, ncu_derived,
                                                 sim_metrics, warm_device, write_doc_block, write_json_atomic)
from simt_sim.config import preset as _preset  # noqa: E402

LEVELS = (1, 2, 4, 8, 16, 32)
SWEEP = (("sibenik", 1), ("sibenik", 3), ("conference", 1))
KERNEL = "persistent"
REPEATS = 9
LAUNCH_OVERHEAD_MS = 0.0103  # the CUDA events' launch overhead per launch (median of 66 profiled configurations)


def _event_ms(cp, launch, reset, repeats: int = REPEATS) -> tuple[float, list]:
    """CUDA-event times (ms) of repeats + 1 launches, reset() before each; the median of all but the
    first (which warms L2 and the instruction cache), and those times."""
    times = []
    for _ in range(repeats + 1):
        reset()
        a, b = cp.cuda.Event(), cp.cuda.Event()
        a.record()
        launch()
        b.record()
        b.synchronize()
        times.append(cp.cuda.get_elapsed_time(a, b))
    return float(np.median(times[1:])), times[1:]


def _span_cycles(gpu, name: str, args: tuple, spans, runs: int = 4) -> float:
    """The median clock64 span (SM cycles) of one warp's launches of `name`, all but the first run."""
    vals = []
    for _ in range(runs):
        gpu.f(name)((1,), (32,), args)
        gpu.cp.cuda.Device().synchronize()
        vals.append(float(spans.get()[0]))
    return float(np.median(vals[1:]))


def _random_cycle(rng, n: int) -> np.ndarray:
    """next[i] for one random cycle through all n entries (a pointer chase that visits each once)."""
    order = rng.permutation(n)
    nxt = np.empty(n, np.int32)
    nxt[order] = np.roll(order, -1)
    return nxt


def measure(data_dir: str, out_path: str, cubin: str) -> None:
    import cupy as cp

    gpu = GPU(Path(cubin))
    info = _prepare_data(Path(data_dir))
    res = {"device": gpu.props["name"].decode(), "sm_count": gpu.n_sm, "kernel": KERNEL, "block": BLOCK,
           "registers": gpu.f(KERNEL).num_regs, "max_blocks_per_sm": gpu.blocks_per_sm(KERNEL),
           "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"), "repeats": REPEATS, "scenes": info, "configs": {}}
    for scene in sorted({s for s, _ in SWEEP}):
        d = np.load(Path(data_dir) / f"{scene}.npz")
        gpu.upload_scene(d)
        for s, g in SWEEP:
            if s != scene:
                continue
            rays_np = d[f"rays{g}"].astype(np.float32)
            n = len(rays_np)
            rays = cp.asarray(rays_np)
            results = cp.empty((n, 2), cp.int32)
            ray_counter = cp.zeros(1, cp.int32)
            counters = cp.zeros(4, cp.uint64)
            for k in LEVELS:
                grid = gpu.n_sm * k
                ms, times = _event_ms(cp, lambda: gpu.f(KERNEL)((grid,), (BLOCK,), (
                    rays, gpu.nodes, gpu.tris, gpu.tri_index, results, np.int32(n), ray_counter, counters)),
                    lambda: (ray_counter.fill(0), results.fill(-7)))
                r = results.get()
                chk = hit_check(r[:, 0].view(np.float32), r[:, 1], d[f"ref_t{g}"], d[f"ref_tri{g}"])
                res["configs"][f"{key(s, g, KERNEL)}@{k}"] = {
                    "blocks_per_sm": k, "grid": grid, "rays": n, "kernel_ms": ms, "kernel_ms_all": times,
                    "mrays_per_s": n / (ms / 1e3) / 1e6, **chk}
                print(f"{s}/{g} k={k:2d}: {n / ms / 1e3:8.1f} Mrays/s  valid {chk['validated']}", flush=True)
                write_json_atomic(out_path, res)
    write_json_atomic(out_path, res)


def simulate_one(args) -> tuple:
    cfg_key, k, measured_path = args[:3]
    knobs = args[3] if len(args) > 3 else None  # preset overrides for a what-if
    # "port_schedule": depth_first's port_schedule=True, as the H100 correlation builds the programs;
    # "study": the study's step order (the what-ifs before it was adopted)
    step = args[4] if len(args) > 4 else "port_schedule"
    port_triangle_test = bool(args[5]) if len(args) > 5 else False  # the port's ray-triangle test
    port_ray_setup = bool(args[6]) if len(args) > 6 else False  # the port's 1/d
    from simt_sim.config import preset
    from traversal_programs import depth_first as DF
    from traversal_programs.study import check_hits, prepare


    meas = json.loads(Path(measured_path).read_text())
    scene, gen, kernel = cfg_key.split("/")
    work = prepare(scene, WIDTH, HEIGHT, 1, 1)
    r = work.rays(0, int(gen))
    if digest(r.rays, r.reference.t, r.reference.tri) != meas["scenes"][scene][f"digest_rays{gen}"]:
        raise RuntimeError(f"{cfg_key}: rays differ from the device's")
    orig = DF.build_kernel(kernel, two_operand_minmax=True, port_schedule=step == "port_schedule",
                           port_triangle_test=port_triangle_test, port_ray_setup=port_ray_setup)
    prog = _relabel_memory(orig)
    base = preset("H100").with_(**(knobs or {}))
    per_warp = -(-orig.n_regs * 32 // base.register_alloc_unit) * base.register_alloc_unit
    # exactly k resident blocks per SM: the register file holds k blocks' warps
    cfg = base.with_(registers_per_sm=k * (BLOCK // 32) * per_warp)
    assert cfg.occupancy(BLOCK, orig.n_regs, orig.shared_bytes)["blocks_per_sm"] == k
    t0 = time.time()
    dev = warm_device(cfg)
    run = DF.trace(dev, kernel, work.bvh, r.rays, scene_addrs=DF.upload_scene(dev, work.bvh), program=prog)
    check_hits(run, r, f"{cfg_key} at {k} blocks per SM")
    rec = sim_metrics([run.stats], [prog], [orig], r.n_rays)
    rec |= {"blocks_per_sm": k, "grid": run.grid, "n_sm": cfg.n_sm, "rays": int(r.n_rays), "validated": True,
            "sim_wall_s": time.time() - t0, "step": step, "knobs": knobs or {}}
    if port_triangle_test:
        rec["port_triangle_test"] = True
    if port_ray_setup:
        rec["port_ray_setup"] = True
    rec["config"] = {"l2_hit_latency": cfg.l2_hit_latency, "dram_latency": cfg.dram_latency}
    return f"{cfg_key}@{k}", rec


PORT_SCHEDULE_FULL = (("sibenik/1/persistent", 32), ("conference/1/persistent", 32), ("sibenik/3/persistent", 32),
                      ("sibenik/1/persistent", 2))


def port_schedule_full(measured: str, out: str, jobs: int = 2) -> dict:
    """The port-schedule what-if on the whole simulated card (132 SMs, every ray) at the occupancy
    sweep's block counts: the study's step and the port's (depth_first's port_schedule), both with
    MEASURED_KNOBS, and the port's alone (BEFORE_KNOBS) on the first configuration; against the GPU's
    measured speed. (The committed records ran the port's step before it had its three FMULs.)"""
    meas = json.loads(Path(measured).read_text())
    full = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    res = full.setdefault("occupancy", {})
    todo = [(c, k, measured, MEASURED_KNOBS, step) for step in ("port_schedule", "study") for c, k in PORT_SCHEDULE_FULL]
    todo.append((PORT_SCHEDULE_FULL[0][0], PORT_SCHEDULE_FULL[0][1], measured, BEFORE_KNOBS, "port_schedule"))
    name = lambda t: f"{t[0]}@{t[1]} {t[4]}" + (" + measured knobs" if t[3] == MEASURED_KNOBS else "")  # noqa: E731
    todo = [t for t in todo if name(t) not in res]

    def gpu(t, rec):
        rec["gpu_mrays_per_s"] = meas["configs"][f"{t[0]}@{t[1]}"]["mrays_per_s"]
    _simulate_whatifs(todo, jobs, out, full, res, name, gpu)
    return res


def _simulate_whatifs(todo, jobs, out, full, res, name, add_gpu) -> None:
    """simulate_one over `todo` in a process pool; each record, with the GPU's speed (add_gpu), goes into
    res[name(task)] and `full` is written to `out` as it comes, so that an interrupted run resumes."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(jobs) as ex:
        futures = {ex.submit(simulate_one, t): t for t in todo}
        for fut in as_completed(futures):
            t, (_, rec) = futures[fut], fut.result()
            add_gpu(t, rec)
            res[name(t)] = rec
            write_json_atomic(out, full)
            print(f"{name(t):60s} {rec['mrays_per_s']:8.1f} Mrays/s, GPU {rec['gpu_mrays_per_s']:.1f} "
                  f"({rec['mrays_per_s'] / rec['gpu_mrays_per_s'] - 1:+.1%}; {rec['sim_wall_s']:.0f} s)", flush=True)


def port_schedule_correlation(timing_measured: str, timing_ncu: str, out: str, kernels=None, jobs: int = 2,
                              generations=None) -> dict:
    """The port-schedule what-if (with MEASURED_KNOBS) on the full-occupancy comparison's configurations
    of `kernels` (gpu_timing_correlation's: the whole card, every ray, the blocks per SM the driver
    reported): simulated Mrays/s against the measured one, by events and over ncu's kernel time."""
    from traversal_programs import depth_first as DF

    kernels = tuple(kernels or DF.PORT_LOAD_SCHEDULE)
    meas = json.loads(Path(timing_measured).read_text())
    ncu = json.loads(Path(timing_ncu).read_text())
    full = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    res = full.setdefault("correlation", {})
    todo = [(c, meas["blocks_per_sm"][c.split("/")[2]], timing_measured, MEASURED_KNOBS, "port_schedule")
            for c in sorted(meas["configs"]) if c.split("/")[2] in kernels and c not in res]
    todo = [t for t in todo if not generations or int(t[0].split("/")[1]) in generations]
    todo.sort(key=lambda t: int(t[0].split("/")[1]))  # primary rays first

    def gpu(t, rec):
        m = meas["configs"][t[0]]
        rec["gpu_mrays_per_s"] = m["mrays_per_s"]
        rec["gpu_mrays_per_s_kernel_time"] = kernel_time_speed(m, ncu_derived(ncu[t[0]]))
    _simulate_whatifs(todo, jobs, out, full, res, lambda t: t[0], gpu)
    return res


PORT_DOC_BEGIN, PORT_DOC_END = "<!-- port-schedule:begin -->", "<!-- port-schedule:end -->"


def port_schedule_summary(res: dict, simulated: dict) -> dict:
    """Errors of the study's programs (timing_simulated.json, whole card) and of the port-schedule
    what-if against the GPU's speed by events and over ncu's kernel time, per configuration and by
    generation."""
    rows = []
    for c, r in sorted(res["correlation"].items()):
        study = simulated[f"{c}@132"]["mrays_per_s"]
        g, gk = r["gpu_mrays_per_s"], r["gpu_mrays_per_s_kernel_time"]
        rows.append({"config": c, "generation": int(c.split("/")[1]), "gpu": g, "gpu_kernel_time": gk,
                     "study": study, "port": r["mrays_per_s"], "study_error": study / g - 1,
                     "port_error": r["mrays_per_s"] / g - 1, "study_error_kernel_time": study / gk - 1,
                     "port_error_kernel_time": r["mrays_per_s"] / gk - 1})
    out = {"rows": rows, "by_generation": {}}
    for g in (None, 1, 2, 3):
        rs = [r for r in rows if g is None or r["generation"] == g]
        out["by_generation"]["all" if g is None else g] = {
            k: {"within_15pct": sum(abs(r[k]) <= 0.15 for r in rs), "configs": len(rs),
                "median": float(np.median([r[k] for r in rs]))}
            for k in ("study_error", "port_error", "study_error_kernel_time", "port_error_kernel_time")}
    return out


def port_schedule_table(res: dict, simulated: dict) -> str:
    """Markdown of port_schedule_summary: the generated block of docs/hardware_correlation.md."""
    sm = port_schedule_summary(res, simulated)
    lines = ["| generation | configurations | study's programs: within 15% (events / kernel time) | median error | "
             "port's schedule + measured costs: within 15% (events / kernel time) | median error |",
             "|---|---:|---:|---:|---:|---:|"]
    for g, v in sm["by_generation"].items():
        lines.append(f"| {g} | {v['study_error']['configs']} | {v['study_error']['within_15pct']} / "
                     f"{v['study_error_kernel_time']['within_15pct']} | {v['study_error']['median']:+.1%} / "
                     f"{v['study_error_kernel_time']['median']:+.1%} | {v['port_error']['within_15pct']} / "
                     f"{v['port_error_kernel_time']['within_15pct']} | {v['port_error']['median']:+.1%} / "
                     f"{v['port_error_kernel_time']['median']:+.1%} |")
    lines += ["", "| configuration | GPU Mrays/s (events / kernel time) | study | error | port's schedule | error |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in sm["rows"]:
        lines.append(f"| {r['config']} | {r['gpu']:.0f} / {r['gpu_kernel_time']:.0f} | {r['study']:.0f} | "
                     f"{r['study_error']:+.1%} / {r['study_error_kernel_time']:+.1%} | {r['port']:.0f} | "
                     f"{r['port_error']:+.1%} / {r['port_error_kernel_time']:+.1%} |")
    return "\n".join(lines)


def write_port_docs(doc: str, whatif: str, simulated: str) -> None:
    """Rewrite the port-schedule block of docs/hardware_correlation.md from the committed JSON."""
    write_doc_block(doc, PORT_DOC_BEGIN, PORT_DOC_END, port_schedule_table(
        json.loads(Path(whatif).read_text()), json.loads(Path(simulated).read_text())))


def simulate(measured: str, out: str, jobs: int, only: list[str] | None = None,
             port_triangle_test: bool = False, port_ray_setup: bool = False) -> None:
    """The sweep's configurations (those whose key contains one of `only`, if given) on the whole
    simulated card, into `out` (resumes: configurations already there are skipped)."""
    from concurrent.futures import ProcessPoolExecutor

    meas = json.loads(Path(measured).read_text())
    res = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    todo = [(c.split("@")[0], v["blocks_per_sm"], measured, None, "port_schedule", port_triangle_test, port_ray_setup)
            for c, v in meas["configs"].items()
            if c not in res and (not only or any(o in c for o in only))]
    # the cheap ones (high occupancy) first
    todo.sort(key=lambda t: -t[1])
    with ProcessPoolExecutor(jobs) as ex:
        for k, rec in ex.map(simulate_one, todo):
            res[k] = rec
            write_json_atomic(out, res)
            print(f"{k:34s} {rec['mrays_per_s']:9.1f} Mrays/s ({rec['sim_wall_s']:.0f} s)", flush=True)


SINGLE_RAYS = 2048  # the first rays of the image (two rows of primary rays): one warp takes them 32 at a time
SINGLE_SHAPES = ((1, 32), (1, 64))  # (grid, block): one warp, then two warps of one block on one SM


def measure_single(data_dir: str, out_path: str, cubin: str) -> None:
    """The latency-bound end: the persistent kernel with one warp (and one block of two warps) on
    the whole GPU, over the first SINGLE_RAYS rays of each swept scene-generation."""
    import cupy as cp

    gpu = GPU(Path(cubin))
    _prepare_data(Path(data_dir))
    res = json.loads(Path(out_path).read_text()) if Path(out_path).exists() else {}
    res["single_measured_at"] = time.strftime("%Y-%m-%d %H:%M:%S")
    res["single_device"] = gpu.props["name"].decode()
    single = res.setdefault("single", {})
    for scene in sorted({s for s, _ in SWEEP}):
        d = np.load(Path(data_dir) / f"{scene}.npz")
        gpu.upload_scene(d)
        for s, g in SWEEP:
            if s != scene:
                continue
            rays_np = d[f"rays{g}"][:SINGLE_RAYS].astype(np.float32)
            n = len(rays_np)
            rays, results = cp.asarray(rays_np), cp.empty((n, 2), cp.int32)
            ray_counter, counters = cp.zeros(1, cp.int32), cp.zeros(4, cp.uint64)
            for grid, block in SINGLE_SHAPES:
                ms, times = _event_ms(cp, lambda: gpu.f(KERNEL)((grid,), (block,), (
                    rays, gpu.nodes, gpu.tris, gpu.tri_index, results, np.int32(n), ray_counter, counters)),
                    lambda: ray_counter.fill(0))
                r = results.get()
                chk = hit_check(r[:, 0].view(np.float32), r[:, 1], d[f"ref_t{g}"][:n], d[f"ref_tri{g}"][:n])
                single[f"{key(s, g, KERNEL)}@{grid}x{block}"] = {"grid": grid, "block": block, "rays": n, "kernel_ms": ms,
                                                                 "kernel_ms_all": times, **chk}
                print(f"{s}/{g} {grid}x{block}: {ms * 1e3:8.1f} us  valid {chk['validated']}", flush=True)
    write_json_atomic(out_path, res)


def simulate_single(measured: str, out: str, branch_latency: int | None = None, only_1x32: bool = False,
                    knobs: dict | None = None) -> dict:
    """The same launches on one simulated H100 SM (one warp or one block; nothing else contends).
    branch_latency: a what-if value for the preset's (then the records go to `branch_latency_whatif`)."""
    from simt_sim.config import preset

    meas = json.loads(Path(measured).read_text())
    res = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    if knobs:  # a what-if: returned, not written
        single = {}
    elif branch_latency is None:
        single = res.setdefault("single", {})
    else:
        single = res.setdefault("branch_latency_whatif", {}).setdefault(str(branch_latency), {})
    for c, m in meas.get("single", {}).items():
        if only_1x32 and not c.endswith("@1x32"):
            continue
        cfg = preset("H100").with_(n_sm=1)
        whatif = branch_latency is not None or bool(knobs)
        if whatif:  # the what-ifs of the study's step on the preset before it had the measured knobs
            cfg = cfg.with_(**BEFORE_KNOBS)
        if branch_latency is not None:
            cfg = cfg.with_(branch_latency=branch_latency)
        if knobs:
            cfg = cfg.with_(**knobs)
        st, chk = _lone_warp_launch(c, m, cfg, port_schedule=not whatif)
        states = {}
        for per_region in st.warp_states.values():
            for k_, v_ in per_region.items():
                states[k_] = states.get(k_, 0) + int(v_)
        single[c] = {"cycles": st.cycles, "time_s": st.time_s, "kernel_ms": st.time_s * 1e3,
                     "warp_insts": st.total("warp_insts"), "warp_states": states, **chk}
        print(f"{c}: {st.cycles} cycles, {st.time_s * 1e6:.1f} us (GPU {m['kernel_ms'] * 1e3:.1f} us)", flush=True)
        if not knobs:
            write_json_atomic(out, res)
    return single


LATENCY_KERNELS = {"lat_ffma": 8, "lat_fmin": 8, "lat_fmin_fmax": 16, "lat_imad": 8, "lat_fsetp_sel": 16, "lat_rcp": 8,
                   "lat_ldl": 8}  # kernel -> dependent operations per loop iteration


def measure_latency(out_path: str, cubin: str, iters: int = 4096) -> None:
    """Dependent-issue latency of the instructions the traversal loops chain (one warp, one chain):
    SM cycles per operation from the warp's clock64 span (loop overhead included, about 1 of 8-16)."""
    import cupy as cp

    gpu = GPU(Path(cubin))
    res = json.loads(Path(out_path).read_text()) if Path(out_path).exists() else {}
    lat = res.setdefault("latency", {})
    res["latency_device"] = gpu.props["name"].decode()
    spans, sink = cp.zeros(1, cp.int64), cp.zeros(1, cp.uint32)
    for name, per in LATENCY_KERNELS.items():  # the first run warms the instruction cache
        lat[name] = _span_cycles(gpu, name, (np.int32(iters), spans, sink), spans) / (per * iters)
        print(f"{name:16s} {lat[name]:6.2f} cycles per dependent operation", flush=True)
    # broadcast loads (every lane the same address) through the read-only path: a random cycle over a
    # 32 KB table (2 K int4 or 8 K int entries), warmed inside each launch by a first untimed chase (a
    # launch starts with its L1 invalidated): L1 hits
    rng = np.random.default_rng(1)
    for name, words, stride in (("lat_ldg128", 1 << 11, 4), ("lat_ldg32", 1 << 13, 1)):
        table = np.zeros((words, stride), np.int32)
        table[:, 0] = _random_cycle(rng, words)
        dt = cp.asarray(table.ravel())
        lat[name] = _span_cycles(gpu, name, (dt, np.int32(iters // 8), spans, sink), spans) / (8 * (iters // 8))
        print(f"{name:16s} {lat[name]:6.2f} cycles per dependent load ({words} entries)", flush=True)
    # constant-bank loads: a random cycle through the kernel's 256-entry __constant__ table
    cp.ndarray((256,), cp.int32, gpu.mod.get_global("c_chase"))[...] = cp.asarray(_random_cycle(rng, 256))
    lat["lat_ldc"] = _span_cycles(gpu, "lat_ldc", (np.int32(iters // 8), spans, sink), spans) / (8 * (iters // 8))
    print(f"{'lat_ldc':16s} {lat['lat_ldc']:6.2f} cycles per dependent constant load", flush=True)
    write_json_atomic(out_path, res)


LOOP_ITERS = (256, 512)  # the per-iteration cost is the difference of two spans (setup and drain cancel)
LOOP_BASE = 8  # the second base of lat_loop_rolled's trip counts (1-8, then 9-16)


def lcg_trip_counts(iters: int, uniform: bool, base: int = 0) -> np.ndarray:
    """Inner-loop trip counts of lat_loop: (iters, 32) per lane, as the kernel's LCG draws them."""
    x = np.full(32, 12345, np.uint64) if uniform else (12345 + np.arange(32, dtype=np.uint64) * 2654435761) % 2**32
    out = np.empty((iters, 32), np.int64)
    for i in range(iters):
        x = (x * 1664525 + 1013904223) % 2**32
        out[i] = (x >> 29) + 1 + base
    return out


def measure_loop(out_path: str, cubin: str) -> None:
    """SM cycles per outer iteration of lat_loop (one warp), uniform and divergent trip counts."""
    import cupy as cp

    gpu = GPU(Path(cubin))
    res = json.loads(Path(out_path).read_text()) if Path(out_path).exists() else {}
    spans, sink = cp.zeros(1, cp.int64), cp.zeros(32, cp.float32)
    loop = res.setdefault("loop", {"device": gpu.props["name"].decode()})
    for kernel, base in (("lat_loop", 0), ("lat_loop_rolled", 0), ("lat_loop_rolled", LOOP_BASE)):
        for uniform in (1, 0):
            cyc = {}
            for iters in LOOP_ITERS:
                cyc[iters] = _span_cycles(gpu, kernel, (np.int32(iters), np.int32(uniform), spans, sink, np.int32(base)),
                                          spans)
            per = (cyc[LOOP_ITERS[1]] - cyc[LOOP_ITERS[0]]) / (LOOP_ITERS[1] - LOOP_ITERS[0])
            name = f"{kernel}_{'uniform' if uniform else 'divergent'}" + (f"_base{base}" if base else "")
            loop[name] = {"spans": cyc, "cycles_per_outer_iteration": per}
            print(f"{name}: {per:.1f} SM cycles per outer iteration", flush=True)
    write_json_atomic(out_path, res)


def simulate_loop(out: str | None, taken: int = 0, divergent: int = 0, knobs: dict | None = None) -> dict:
    """lat_loop's twin in the simulator's ISA on one H100 SM, one warp (taken / divergent: the preset's
    branch knobs for a what-if; knobs: further preset fields; out None: return the cycles without writing)."""
    from simt_sim.builder import KernelBuilder
    from simt_sim.config import preset
    from simt_sim.device import Device

    res = {}
    for uniform, base in ((1, 0), (0, 0), (1, LOOP_BASE), (0, LOOP_BASE)):
        cyc = {}
        for iters in LOOP_ITERS:
            b = KernelBuilder("lat_loop")
            tid = b.s2r("tid")
            x = b.mov(12345)
            if not uniform:
                b.imad(tid, b.mov(2654435761), x, out=x)
            f = b.fadd(b.i2f(tid), 1.0)
            a_, c_ = b.mov(1664525), b.mov(1013904223)
            i = b.mov(0)
            with b.while_(lambda: b.isetp("lt", i, iters)):
                b.imad(x, a_, c_, out=x)
                n = b.iadd(b.shr(x, 29), 1 + base)
                j = b.mov(0)
                with b.while_(lambda: b.isetp("lt", j, n)):
                    b.ffma(f, 0.999, 0.5, out=f)
                    b.iadd(j, 1, out=j)
                b.iadd(i, 1, out=i)
            b.st("global", b.imad(tid, 4, b.param("out")), f)
            prog = b.build()
            dev = Device(preset("H100").with_(n_sm=1, taken_branch_latency=taken, divergent_branch_latency=divergent,
                                              **(knobs or {})))
            st = dev.launch(prog, 1, 32, {"out": dev.malloc(128)})
            cyc[iters] = st.cycles
        per = (cyc[LOOP_ITERS[1]] - cyc[LOOP_ITERS[0]]) / (LOOP_ITERS[1] - LOOP_ITERS[0])
        name = ("uniform" if uniform else "divergent") + (f"_base{base}" if base else "")
        res[name] = {"cycles": cyc, "cycles_per_outer_iteration": per}
    if out is None:
        return res
    full = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    full["loop"] = res
    write_json_atomic(out, full)
    return res


# the GPU's lat_loop_rolled records and the simulated twin's names for the same four launches
LOOP_PAIRS = {"lat_loop_rolled_uniform": "uniform", "lat_loop_rolled_divergent": "divergent",
              "lat_loop_rolled_uniform_base8": "uniform_base8", "lat_loop_rolled_divergent_base8": "divergent_base8"}
TAKEN_GRID, DIVERGENT_GRID = (8, 10, 12, 14, 16, 18), (8, 12, 16, 20, 24, 28)


def ldc_whatif(measured: str, out: str, chain: int = 7) -> dict:
    """What-if on the program, not the model: the CUDA port's inner step starts by reloading the node
    pointer from the constant bank (LDC, 34 cycles measured) before its IMAD.WIDE, where the simulated
    step's address is one imad. Stand-in: `chain` dependent `iadd t, t, 0` (4 cycles each) on the
    pointer before the address; the lone warp's GPU / simulated time with and without it."""
    import traversal_programs.depth_first as DF

    study_step = DF._inner_step

    def step(b, r, nodes, n=0):
        t = b.mov(nodes)
        for _ in range(n):
            b.iadd(t, 0, out=t)
        return study_step(b, r, t)

    meas = json.loads(Path(measured).read_text())
    res = {}
    for n in (0, chain):
        with inner_step(lambda b, r, nodes, n=n: step(b, r, nodes, n)):
            single = simulate_single_programs(meas)
        res[str(n)] = {c: (meas["single"][c]["kernel_ms"] - LAUNCH_OVERHEAD_MS) / v for c, v in single.items()}
    full = json.loads(Path(out).read_text())
    full["ldc_whatif"] = {"chain": chain, "gpu_over_sim_by_chain": res,
                          "ldc_cycles_measured": meas["latency"].get("lat_ldc")}
    write_json_atomic(out, full)
    return full["ldc_whatif"]


def cubin_sass_rows(text: str) -> dict:
    """cuobjdump -sass output (results/h100/gpu_kernels_sass.txt.gz: the cubin that pack compiles
    here and the device runs) -> {kernel: [(address, 0, 0, SASS text)]}, in sass_source_rows' shape."""
    import re

    funcs, cur = {}, None
    for line in text.splitlines():
        m = re.search(r"Function : (\S+)", line)
        if m:
            cur = funcs.setdefault(m.group(1), [])
            continue
        m = re.match(r"\s*/\*([0-9a-f]{4,})\*/\s+(.*?)\s*;", line)
        if m and cur is not None:
            cur.append((int(m.group(1), 16), 0, 0, m.group(2).strip()))
    return funcs


def box_load_order(rows) -> list:
    """(offset, slab instructions before it) of the inner step's box loads in a kernel's SASS: from the
    step's LDC of the node pointer (c[0x0][0x218]) to its first FSETP."""
    i = next(i for i, (_, e, _, t) in enumerate(rows) if t.startswith("LDC.64") and "c[0x0][0x218]" in t and
             any("LDG.E.128" in rows[j][3] for j in range(i + 1, min(i + 5, len(rows)))))
    order, seen_arith = [], 0
    for _, _, _, t in rows[i:]:
        op = t.split()[1] if t.startswith("@") else t.split()[0]
        if op.startswith("FSETP"):
            break
        if op.startswith("LDG.E.128"):
            off = t.split("+")[-1].rstrip("]") if "+0x" in t else "0x0"
            order.append((off, seen_arith))
        elif op.startswith(("FFMA", "FMNMX")):
            seen_arith += 1
    return order


def load_schedule(rows) -> str:
    """The box-load schedule of a kernel's inner step in its SASS (sass_source_rows of an ncu source
    page, or cubin_sass_rows): which of the loads of offsets 0x0 / 0x10 / 0x20 come before any of the
    step's arithmetic (box_load_order)."""
    order = box_load_order(rows)
    before = {off for off, n in order if n == 0}
    if before == {"0x0", "0x10", "0x20"}:
        return "together"
    if before == {"0x0"}:
        return "split_child"
    raise ValueError(f"unrecognised load schedule {order}")


@contextlib.contextmanager
def inner_step(step):
    """depth_first builds its programs with `step` as the inner step (None: the study's) inside the
    block, and with the study's again after it (also in a pool's worker that runs other tasks next)."""
    from traversal_programs import depth_first as DF

    study_step = DF._inner_step
    DF._inner_step = step or study_step
    try:
        yield
    finally:
        DF._inner_step = study_step


# the preset knobs the device measured, which the port-schedule what-if added and the H100 / H200 presets now
# have (read from the preset): a dependent constant-bank load (lat_ldc, 34 cycles) and the loop benchmark's
# fitted branch costs (calibrate_branches); BEFORE_KNOBS: the presets before (alu_latency / branch_latency,
# and the L2 and DRAM latencies before the footprint chase, l2_footprint_h200.json, replaced them: the
# diagnosis' archived records, *_study_step.json, ran with these)
MEASURED_KNOBS = {k: getattr(_preset("H100"), k) for k in ("const_latency", "taken_branch_latency",
                                                            "divergent_branch_latency")}
L2_BEFORE = {"l2_hit_latency": 378, "dram_latency": 376}
# the L1 data stage (measured 2026-12-24, l1_data_measured_h200.json) came after every record of this
# module: they ran without it
DATA_STAGE_OFF = {"l1_load_cycles_per_word": 0.0, "l1_vector_load_latency": 0.0, "l1_load_group_latency": 0.0,
                  "l1_data_stage_pipelined": False}
BEFORE_KNOBS = {k: 0 for k in MEASURED_KNOBS} | L2_BEFORE | DATA_STAGE_OFF


def port_schedule_whatif(measured: str, lone: str, out: str) -> dict:
    """The lone warps again, with the study's step and with the port's (depth_first's port_schedule), on
    the H100 preset before it had the measured knobs (BEFORE_KNOBS) and with them (MEASURED_KNOBS): cycles
    per inner step and the launch's time, against the GPU's. (The committed records ran the port's step
    before it had its three FMULs.)"""
    from simt_sim.config import preset
    from traversal_programs import depth_first as DF

    meas = json.loads(Path(measured).read_text())
    lw = json.loads(Path(lone).read_text())
    res = {"knobs": MEASURED_KNOBS, "configs": {}}
    for program in ("study", "port_schedule"):
        prog = DF.build_kernel(KERNEL, two_operand_minmax=True, port_schedule=program == "port_schedule")
        for knobs in (BEFORE_KNOBS, MEASURED_KNOBS):
            cfg = preset("H100").with_(n_sm=1, **knobs)
            name = program + (" + measured knobs" if knobs == MEASURED_KNOBS else "")
            for c in lw["configs"]:
                st, chk = _lone_warp_launch(c, meas["single"][c], cfg, port_schedule=program == "port_schedule")
                sim = sim_region_cycles(st, prog)
                gpu = lw["configs"][c]["gpu"]
                rec = res["configs"].setdefault(c, {"gpu_cycles_per_step": gpu["regions"]["traversal"]["cycles"]
                                                    / gpu["steps"], "gpu_warp_cycles": gpu["warp_cycles"]})
                rec[name] = {"cycles_per_step": sim["regions"]["traversal"]["cycles"] / sim["steps"],
                             "warp_cycles": sim["warp_cycles"], "warp_insts": st.total("warp_insts"),
                             "traversal_insts_per_step": sim["regions"]["traversal"]["warp_insts"] / sim["steps"],
                             "validated": chk["validated"]}
                print(f"{c} {name:34s} {rec[name]['cycles_per_step']:6.1f} cycles per step (GPU "
                      f"{rec['gpu_cycles_per_step']:.1f}); warp cycles GPU / sim "
                      f"{gpu['warp_cycles'] / sim['warp_cycles']:.2f}", flush=True)
    full = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    full["lone_warp"] = res
    write_json_atomic(out, full)
    return res


def _lone_warp_launch(c: str, m: dict, cfg, port_schedule: bool = True, port_triangle_test: bool = False,
                      port_ray_setup: bool = False, port_tris_reload: bool = False):
    """One measured lone-warp launch `c` (record m: grid, block, rays) on a simulated config; returns
    (KernelStats, hit check). The program is depth_first's in the two-operand form and, with
    port_schedule, the port's step order (what-ifs may patch its builder's inner step); with
    port_triangle_test, the port's ray-triangle test; with port_ray_setup, the port's 1/d."""
    from traversal_programs import depth_first as DF
    from traversal_programs.study import prepare

    scene, gen, kernel = c.split("@")[0].split("/")
    work = prepare(scene, WIDTH, HEIGHT, 1, 1)
    gr = work.rays(0, int(gen))
    n = m["rays"]
    prog = DF.build_kernel(kernel, two_operand_minmax=True, port_schedule=port_schedule,
                           port_triangle_test=port_triangle_test, port_ray_setup=port_ray_setup,
                           port_tris_reload=port_tris_reload)
    dev = warm_device(cfg)
    addrs = DF.upload_scene(dev, work.bvh)
    args = dict(addrs, rays=dev.upload(gr.rays[:n]), results=dev.malloc(8 * n), n_rays=n,
                counter=dev.upload(np.zeros(1, np.uint32)))
    st = dev.launch(prog, m["grid"], m["block"], args)
    o = dev.download(args["results"], 2 * n, np.uint32).reshape(n, 2)
    chk = hit_check(o[:, 0].view(np.float32).copy(), o[:, 1].view(np.int32).copy(), gr.reference.t[:n],
                    gr.reference.tri[:n])
    if not chk["validated"]:
        raise RuntimeError(f"{c}: simulated hits differ from the reference")
    return st, chk


def simulate_single_programs(meas: dict) -> dict:
    """Simulated ms of the 1x32 lone-warp launches with the study's step as depth_first builds it now
    (ldc_whatif patches it), on the preset before it had the measured knobs."""
    from simt_sim.config import preset

    return {c: _lone_warp_launch(c, m, preset("H100").with_(n_sm=1, **BEFORE_KNOBS), port_schedule=False)[0].time_s
            * 1e3 for c, m in meas["single"].items() if c.endswith("@1x32")}


BRANCH_SWEEP = (("sibenik/1/persistent", 2), ("sibenik/1/persistent", 32), ("conference/1/persistent", 32),
                ("sibenik/3/persistent", 32))


def branch_sweep(measured: str, out: str, jobs: int = 2) -> dict:
    """The fitted branch knobs (calibrate_branches) on the whole card at a few occupancies of the sweep."""
    from concurrent.futures import ProcessPoolExecutor

    res = json.loads(Path(out).read_text())
    cal = res["branch_calibration"]
    knobs = {"taken_branch_latency": cal["taken_branch_latency"], "divergent_branch_latency": cal["divergent_branch_latency"]}
    todo = [(c, k, measured, knobs) for c, k in BRANCH_SWEEP]
    sweep = {}
    with ProcessPoolExecutor(jobs) as ex:
        for key_, rec in ex.map(simulate_one, todo):
            sweep[key_] = {"mrays_per_s": rec["mrays_per_s"], "validated": rec["validated"]}
            print(f"{key_:34s} {rec['mrays_per_s']:9.1f} Mrays/s with {knobs}", flush=True)
    res = json.loads(Path(out).read_text())
    res["branch_calibration"]["sweep"] = sweep
    write_json_atomic(out, res)
    return sweep


def calibrate_branches(measured: str, out: str) -> dict:
    """Fit taken_branch_latency to the GPU's inner-iteration cost of lat_loop_rolled (28 cycles per
    VIADD-ISETP-BRA iteration: eight more trips per outer iteration against eight), then
    divergent_branch_latency to its divergent launches; record both fits and what they do to the lone
    warp of the traversal kernel (a what-if: no preset is changed)."""
    meas = json.loads(Path(measured).read_text())
    g = {v: meas["loop"][k]["cycles_per_outer_iteration"] for k, v in LOOP_PAIRS.items()}
    slope = (g["uniform_base8"] - g["uniform"]) / LOOP_BASE
    grid = {}
    for t in TAKEN_GRID:
        r = simulate_loop(None, t, 0)
        grid[t] = (r["uniform_base8"]["cycles_per_outer_iteration"] - r["uniform"]["cycles_per_outer_iteration"]) / LOOP_BASE
    taken = min(grid, key=lambda t: abs(grid[t] - slope))
    dgrid = {}
    for d in DIVERGENT_GRID:
        r = simulate_loop(None, taken, d)
        dgrid[d] = sum((r[k]["cycles_per_outer_iteration"] / g[k] - 1) ** 2 for k in ("divergent", "divergent_base8"))
    divergent = min(dgrid, key=dgrid.get)
    fitted = simulate_loop(None, taken, divergent)
    single = simulate_single(measured, out, only_1x32=True, knobs={"taken_branch_latency": taken,
                                                                  "divergent_branch_latency": divergent})
    res = json.loads(Path(out).read_text())
    res["branch_calibration"] = {
        "gpu_inner_iteration": slope, "sim_inner_iteration_by_taken": grid, "taken_branch_latency": taken,
        "divergent_fit_error_by_divergent": dgrid, "divergent_branch_latency": divergent,
        "loop": {k: v["cycles_per_outer_iteration"] for k, v in fitted.items()},
        "single": {c: {"kernel_ms": v["kernel_ms"]} for c, v in single.items()}}
    write_json_atomic(out, res)
    return res["branch_calibration"]



def parse_single_profile(folder: str, measured: str) -> None:
    """experiments/gpu_single_warp_profile.sh's ncu output (raw page of each lone-warp launch) ->
    `single_stalls` in the measured JSON: the warp's cycles by stall reason, its instructions."""
    import csv

    res = json.loads(Path(measured).read_text())
    out = res.setdefault("single_stalls", {})
    for f in sorted(Path(folder).glob("raw_*.csv")):
        rows = list(csv.reader(open(f, newline="")))
        start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
        header, data = rows[start], rows[start + 2]
        val = {c: float(v.replace(",", "")) for c, v in zip(header, data)
               if c.startswith(("smsp__", "gpu__")) and v.replace(",", "").replace(".", "").isdigit()}
        stalls = {c.split("stalled_")[1].split(".")[0]: v for c, v in val.items()
                  if "issue_stalled" in c and "not_issued" not in c}
        scene, gen = f.stem[len("raw_"):].rsplit("_", 1)
        out[f"{scene}/{gen}/{KERNEL}@1x32"] = {"warp_insts": val["smsp__inst_executed.sum"],
                                               "warp_cycles": val["smsp__warps_active.sum"],
                                               "stall_cycles": stalls}
    write_json_atomic(measured, res)


# GPU stall reasons -> the simulator's warp states, for one lone warp (no other warp to select)
SINGLE_GROUPS = {"dependency": ("wait", "short_scoreboard", "branch_resolving"), "memory": ("long_scoreboard",),
                 "issue": ("selected",)}


def single_breakdown(meas: dict, sim: dict) -> dict:
    """Cycles per warp instruction of the lone warp, by group, GPU against simulator."""
    out = {}
    for c, g in meas.get("single_stalls", {}).items():
        s = sim.get("single", {}).get(c, {}).get("warp_states")
        if not s:
            continue
        gi = g["warp_insts"]
        gpu = {k: sum(g["stall_cycles"].get(r, 0.0) for r in rs) / gi for k, rs in SINGLE_GROUPS.items()}
        si = sim["single"][c]["warp_insts"]
        simd = {"dependency": s.get("scoreboard", 0) / si, "memory": (s.get("memory", 0) + s.get("mshr", 0)) / si,
                "unit_busy": s.get("unit_busy", 0) / si, "issue": s.get("selected", 0) / si}
        out[c] = {"gpu_cycles_per_inst": g["warp_cycles"] / gi, "sim_cycles_per_inst": sum(s.values()) / si,
                  "gpu": gpu, "sim": simd, "gpu_over_sim_insts": gi / si}
    return out


# The persistent kernel's traversal and intersection loops in its sm_90 SASS (gpu_kernels.cu as the device
# compiled it for the lone-warp profiles), as offsets from the kernel's first instruction: [start, end).
# The rest (ray fetch, setup, reciprocals, the outer loop, the result store) is "fetch / other". Each
# boundary's mnemonic is checked, so that a recompiled port with another layout fails loudly.
PERSISTENT_SASS_REGIONS = (("traversal", 0x760, 0xbe0), ("intersection", 0xbe0, 0x10d0))
PERSISTENT_SASS_MARKS = {0x760: "ISETP.GT.U32.AND", 0x790: "LDC.64", 0xbe0: "ISETP.GT.AND", 0x10d0: "ISETP.NE.AND"}
PERSISTENT_STEP_HEAD = 0x790  # the inner step's first instruction: its executions are the warp's steps


def sass_source_rows(path) -> list[tuple[int, int, float, str]]:
    """ncu's source page (--page source --csv --print-source sass) of one kernel: (offset from the
    first instruction, warp executions, warp-state samples, SASS text) per instruction, each once."""
    import csv

    rows = list(csv.reader(open(path, newline="")))
    # a file may hold several launches' pages, each from a "Kernel Name" row on: the first one
    starts = [i for i, r in enumerate(rows) if r and r[0] == "Kernel Name"] + [len(rows)]
    rows = rows[starts[0]:starts[1]]
    h = rows[1]
    ia, isrc, iex, ism = (h.index(c) for c in ("Address", "Source", "Instructions Executed",
                                               "Warp Stall Sampling (All Samples)"))
    seen = {}
    for r in rows[2:]:
        if len(r) > iex and r[iex].strip().isdigit() and r[ia] not in seen:
            seen[r[ia]] = (int(r[iex]), float(r[ism] or 0), r[isrc].strip())
    base = min(int(a, 16) for a in seen)
    return sorted((int(a, 16) - base, e, smp, txt) for a, (e, smp, txt) in seen.items())


def raw_metric(path, name: str) -> float:
    """One metric of ncu's raw page (--page raw --csv --print-units base) of a one-launch report."""
    import csv

    rows = list(csv.reader(open(path, newline="")))
    start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
    return float(dict(zip(rows[start], rows[start + 2]))[name].replace(",", ""))


def gpu_region_cycles(rows, warp_cycles: float) -> dict:
    """The lone warp's cycles per region on the GPU: each region's share of the warp-state samples
    times the launch's warp cycles (smsp__warps_active); its instructions and its steps."""
    by_off = {o: (e, smp, txt) for o, e, smp, txt in rows}
    for off, mnem in PERSISTENT_SASS_MARKS.items():
        if off not in by_off or mnem not in by_off[off][2]:
            raise RuntimeError(f"SASS offset {off:#x}: expected {mnem}, found {by_off.get(off, (0, 0, 'nothing'))[2]!r}"
                               " (the port was compiled differently: update PERSISTENT_SASS_REGIONS)")
    total = sum(smp for _, _, smp, _ in rows)
    out = {}
    for name, lo, hi in PERSISTENT_SASS_REGIONS:
        sel = [(e, smp) for o, e, smp, _ in rows if lo <= o < hi]
        out[name] = {"samples": sum(smp for _, smp in sel), "warp_insts": sum(e for e, _ in sel)}
    rest = [(e, smp) for o, e, smp, _ in rows if not any(lo <= o < hi for _, lo, hi in PERSISTENT_SASS_REGIONS)]
    out["fetch / other"] = {"samples": sum(smp for _, smp in rest), "warp_insts": sum(e for e, _ in rest)}
    for v in out.values():
        v["cycles"] = v["samples"] / total * warp_cycles
    steps = by_off[PERSISTENT_STEP_HEAD][0]
    lo, hi = PERSISTENT_SASS_REGIONS[0][1:]
    # the traversal loop instruction by instruction: executions and cycles per inner step
    step = [[o, txt, e, smp / total * warp_cycles / steps] for o, e, smp, txt in rows if lo <= o < hi]
    return {"regions": out, "samples": total, "steps": steps, "warp_cycles": warp_cycles, "traversal_loop": step}


def sim_region_cycles(st, prog) -> dict:
    """The simulated lone warp's cycles per region (st.per_pc's warp_cycles summed over each region's
    instructions), its instructions and its steps (executions of the traversal's first node load)."""
    from simt_sim import isa

    names = {"fetch": "fetch / other", "other": "fetch / other"}
    out = {}
    loop = []
    for pc, ins in enumerate(prog.instructions()):
        if prog.regions[ins.region] == "traversal":
            loop.append([pc, isa.disassemble_one(ins), int(st.per_pc["warp_insts"][pc]),
                         int(st.per_pc["warp_cycles"][pc])])
        r = names.get(prog.regions[ins.region], prog.regions[ins.region])
        v = out.setdefault(r, {"cycles": 0, "warp_insts": 0})
        v["cycles"] += int(st.per_pc["warp_cycles"][pc])
        v["warp_insts"] += int(st.per_pc["warp_insts"][pc])
    head = next(pc for pc, ins in enumerate(prog.instructions())
                if prog.regions[ins.region] == "traversal" and ins.op.startswith("ld.ro") and ins.imm == 0)
    steps = int(st.per_pc["warp_insts"][head])
    for row in loop:
        row[3] /= steps
    return {"regions": out, "steps": steps, "warp_cycles": int(sum(st.per_pc["warp_cycles"])), "cycles": st.cycles,
            "traversal_loop": loop}


def lone_warp_regions(measured: str, tgz: str, out: str, port_triangle_test: bool = False,
                      port_ray_setup: bool = False, port_tris_reload: bool = False) -> dict:
    """Where one warp's time goes, by program region, on the GPU (ncu's per-instruction warp-state
    samples of experiments/gpu_single_warp_profile.sh, in `tgz`, scaled to the profiled launch's warp
    cycles) and in the simulator (per-instruction warp cycles of the same launch): cycles per region,
    per inner step and per instruction. The simulated program is the correlation's (the port's step
    order: depth_first's port_schedule) on the H100 preset as it is."""
    import tarfile
    import tempfile

    from simt_sim.config import preset
    from traversal_programs import depth_first as DF

    meas = json.loads(Path(measured).read_text())
    res = {"source": Path(tgz).name, "port_schedule": True, "configs": {}}
    if port_triangle_test:
        res["port_triangle_test"] = True
    if port_ray_setup:
        res["port_ray_setup"] = True
    if port_tris_reload:
        res["port_tris_reload"] = True
    prog = DF.build_kernel(KERNEL, two_operand_minmax=True, port_schedule=True, port_triangle_test=port_triangle_test,
                           port_ray_setup=port_ray_setup, port_tris_reload=port_tris_reload)
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tgz) as tf:
            tf.extractall(tmp, filter="data")
        for csv_path in sorted(Path(tmp).rglob("src_*.csv")):
            scene, gen = csv_path.stem[len("src_"):].rsplit("_", 1)
            c = f"{scene}/{gen}/{KERNEL}@1x32"
            gpu = gpu_region_cycles(sass_source_rows(csv_path), raw_metric(csv_path.with_name(f"raw_{scene}_{gen}.csv"),
                                                                           "smsp__warps_active.sum"))
            st, chk = _lone_warp_launch(c, meas["single"][c], preset("H100").with_(n_sm=1),
                                        port_triangle_test=port_triangle_test, port_ray_setup=port_ray_setup,
                                        port_tris_reload=port_tris_reload)
            sim = sim_region_cycles(st, prog)
            if sim["steps"] != gpu["steps"]:
                raise RuntimeError(f"{c}: {sim['steps']} simulated inner steps against the GPU's {gpu['steps']}")
            res["configs"][c] = {"gpu": gpu, "sim": sim, "validated": chk["validated"]}
            print(f"{c}: " + ", ".join(
                f"{r} {gpu['regions'][r]['cycles'] / sim['regions'][r]['cycles']:.2f}x"
                for r in gpu["regions"] if sim["regions"].get(r, {}).get("cycles")), flush=True)
    write_json_atomic(out, res)
    return res


REGION_ORDER = ("traversal", "intersection", "fetch / other")
LONE_DOC_BEGIN, LONE_DOC_END = "<!-- lone-warp-regions:begin -->", "<!-- lone-warp-regions:end -->"
# the same table for the adopted model (lone_warp_regions.json; the block above: lone_warp_regions_study_step.json)
LONE_ADOPTED_BEGIN, LONE_ADOPTED_END = "<!-- lone-warp-adopted:begin -->", "<!-- lone-warp-adopted:end -->"


def region_table(res: dict) -> str:
    """Markdown: the lone warp's cycles per region, GPU against simulator."""
    lines = ["| launch | region | GPU cycles | sim cycles | GPU / sim | GPU insts / sim insts | cycles per step GPU / sim |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for c, v in res["configs"].items():
        g, s = v["gpu"], v["sim"]
        for r in REGION_ORDER:
            gr, sr = g["regions"][r], s["regions"][r]
            per_step = (f"{gr['cycles'] / g['steps']:.1f} / {sr['cycles'] / s['steps']:.1f}"
                        if r == "traversal" else "")
            lines.append(f"| {c.split('@')[0]} | {r} | {gr['cycles']:,.0f} ({gr['samples']:.0f} samples) | "
                         f"{sr['cycles']:,} | {gr['cycles'] / sr['cycles']:.2f} | "
                         f"{gr['warp_insts'] / sr['warp_insts']:.2f} | {per_step} |")
    return "\n".join(lines)


def compare(meas: dict, sim: dict) -> list[dict]:
    rows = []
    for c, m in meas["configs"].items():
        if c in sim:
            s = sim[c]
            rows.append({"config": c.split("@")[0], "blocks_per_sm": m["blocks_per_sm"], "gpu": m["mrays_per_s"],
                         "sim": s["mrays_per_s"], "error": s["mrays_per_s"] / m["mrays_per_s"] - 1,
                         "sim_issue": s["issue_slot_utilization"], "sim_top": s["top_stalls"][0][0]})
    return sorted(rows, key=lambda r: (r["config"], r["blocks_per_sm"]))


def single_ratios(meas: dict, sim: dict) -> dict:
    """GPU time over simulated time of the single-warp / single-block launches (the GPU's events less
    the 10.3 us median launch overhead of the traversal launches, docs/hardware_correlation.md)."""
    return {c: (m["kernel_ms"] - LAUNCH_OVERHEAD_MS) / sim["single"][c]["kernel_ms"]
            for c, m in meas.get("single", {}).items() if c in sim.get("single", {})}


OCC_ADOPTED_BEGIN, OCC_ADOPTED_END = "<!-- occupancy-adopted:begin -->", "<!-- occupancy-adopted:end -->"


def adopted_table(meas: dict, after: dict, before: dict) -> str:
    """The sweep and the lone warps before (the study's step on the presets without the measured
    costs: occupancy_simulated_study_step.json) and after adopting the port's step order and the costs
    (occupancy_simulated.json): simulated Mrays/s and error against the H100 per configuration, and
    GPU over simulated time of the lone-warp launches."""
    b = {(r["config"], r["blocks_per_sm"]): r for r in compare(meas, before)}
    lines = ["| configuration | blocks per SM | GPU Mrays/s | before | error | after | error |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in compare(meas, after):
        o = b[(r["config"], r["blocks_per_sm"])]
        lines.append(f"| {r['config']} | {r['blocks_per_sm']} | {r['gpu']:.0f} | {o['sim']:.0f} | {o['error']:+.1%} | "
                     f"{r['sim']:.0f} | {r['error']:+.1%} |")
    rb, ra = single_ratios(meas, before), single_ratios(meas, after)
    lines += ["", "| lone-warp launch | GPU / simulated time before | after |", "|---|---:|---:|"]
    lines += [f"| {c} | {rb[c]:.2f} | {ra[c]:.2f} |" for c in sorted(ra)]
    return "\n".join(lines)


OCC_CURRENT_BEGIN, OCC_CURRENT_END = "<!-- occupancy-current:begin -->", "<!-- occupancy-current:end -->"


def sweep_table(meas: dict, columns: dict) -> str:
    """The sweep's simulated Mrays/s and error against the H100 per configuration and k, one column pair
    per simulated record set ({label: records})."""
    comp = {label: {(r["config"], r["blocks_per_sm"]): r for r in compare(meas, sim)} for label, sim in columns.items()}
    first = next(iter(comp.values()))
    lines = ["| configuration | blocks per SM | GPU Mrays/s | " + " | ".join(f"{c} | error" for c in columns) + " |",
             "|---|---:|---:|" + "---:|---:|" * len(columns)]
    for (c, k), r in sorted(first.items()):
        cells = [f"{comp[label][(c, k)]['sim']:.0f} | {comp[label][(c, k)]['error']:+.1%}" for label in columns]
        lines.append(f"| {c} | {k} | {r['gpu']:.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(measured: str, simulated: str) -> str:
    meas, sim = json.loads(Path(measured).read_text()), json.loads(Path(simulated).read_text())
    rows = compare(meas, sim)
    lines = ["| configuration | blocks per SM | GPU Mrays/s | simulated | error | simulated issue use | simulated top stall |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['config']} | {r['blocks_per_sm']} | {r['gpu']:.0f} | {r['sim']:.0f} | {r['error']:+.1%} | "
                     f"{r['sim_issue']:.2f} | {r['sim_top']} |")
    out = "\n".join(lines)
    ratios = single_ratios(meas, sim)
    if ratios:
        out += ("\n\n| launch (grid x block) | GPU us | simulated us | GPU / simulated |\n|---|---:|---:|---:|\n" +
                "\n".join(f"| {c} | {meas['single'][c]['kernel_ms'] * 1e3:.1f} | {sim['single'][c]['kernel_ms'] * 1e3:.1f} "
                          f"| {r:.2f} |" for c, r in ratios.items()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def cmd(name, *positional, jobs=False, cubin=False):
        p_ = sub.add_parser(name)
        for arg in positional:
            p_.add_argument(arg)
        if jobs:
            p_.add_argument("--jobs", type=int, default=2)
        if cubin:
            p_.add_argument("--cubin", default="gpu_kernels.cubin")
        return p_

    cmd("measure", "data", "out", cubin=True)
    p = cmd("simulate", "measured", "out", jobs=True)
    p.add_argument("--only", nargs="*")
    p.add_argument("--port-triangle-test", action="store_true", help="the port's ray-triangle test (the adopted model)")
    p.add_argument("--port-ray-setup", action="store_true", help="the port's 1/d (depth_first's port_ray_setup)")
    cmd("measure-single", "data", "out", cubin=True)
    cmd("measure-latency", "out", cubin=True)
    cmd("measure-loop", "out", cubin=True)
    cmd("simulate-loop", "out")
    cmd("ldc-whatif", "measured", "out")
    cmd("calibrate-branches", "measured", "out")
    cmd("parse-single-profile", "folder", "measured")
    cmd("simulate-single", "measured", "out").add_argument(
        "--branch-latency", type=int, nargs="*", help="what-if values of the preset's branch_latency")
    p = cmd("lone-warp-regions", "measured", "tgz", "out")
    p.add_argument("--port-triangle-test", action="store_true", help="the port's ray-triangle test")
    p.add_argument("--port-ray-setup", action="store_true", help="the port's 1/d")
    p.add_argument("--port-tris-reload", action="store_true", help="the port's per-triangle pointer re-read")
    cmd("port-schedule-whatif", "measured", "lone", "out")
    cmd("port-schedule-full", "measured", "out", jobs=True)
    p = cmd("port-schedule-correlation", "timing_measured", "timing_ncu", "out", jobs=True)
    p.add_argument("--kernels", nargs="*", help="depth-first kernels (default: all ten)")
    p.add_argument("--generations", type=int, nargs="*", help="ray generations (default: 1 2 3)")
    cmd("port-schedule-docs", "doc", "whatif", "simulated")
    cmd("report", "measured", "simulated")
    a = ap.parse_args(argv)
    if a.cmd == "measure":
        measure(a.data, a.out, a.cubin)
    elif a.cmd == "measure-single":
        measure_single(a.data, a.out, a.cubin)
    elif a.cmd == "measure-latency":
        measure_latency(a.out, a.cubin)
    elif a.cmd == "measure-loop":
        measure_loop(a.out, a.cubin)
    elif a.cmd == "simulate-loop":
        print(json.dumps(simulate_loop(a.out), indent=1))
    elif a.cmd == "ldc-whatif":
        print(json.dumps(ldc_whatif(a.measured, a.out), indent=1))
    elif a.cmd == "calibrate-branches":
        print(json.dumps(calibrate_branches(a.measured, a.out), indent=1))
        branch_sweep(a.measured, a.out)
    elif a.cmd == "parse-single-profile":
        parse_single_profile(a.folder, a.measured)
    elif a.cmd == "simulate-single":
        if a.branch_latency:
            for bl in a.branch_latency:
                simulate_single(a.measured, a.out, bl, only_1x32=True)
        else:
            simulate_single(a.measured, a.out)
    elif a.cmd == "simulate":
        simulate(a.measured, a.out, a.jobs, a.only, a.port_triangle_test, a.port_ray_setup)
    elif a.cmd == "port-schedule-whatif":
        port_schedule_whatif(a.measured, a.lone, a.out)
    elif a.cmd == "port-schedule-full":
        port_schedule_full(a.measured, a.out, a.jobs)
    elif a.cmd == "port-schedule-correlation":
        port_schedule_correlation(a.timing_measured, a.timing_ncu, a.out, a.kernels, a.jobs, a.generations)
    elif a.cmd == "port-schedule-docs":
        write_port_docs(a.doc, a.whatif, a.simulated)
    elif a.cmd == "lone-warp-regions":
        print(region_table(lone_warp_regions(a.measured, a.tgz, a.out, a.port_triangle_test, a.port_ray_setup,
                                             a.port_tris_reload)))
    else:
        print(report(a.measured, a.simulated))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
