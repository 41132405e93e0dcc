"""The `simt-sim` command: run (one traversal kernel on a scene), bench (simulator speed),
kernels (list), reproduce (all experiments). It lives in `experiments` because it sits on top of
the dependency arrows (experiments -> traversal_programs -> simt_sim)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Resources of `simt-sim run`, checked before anything is simulated. Memory: 346 bytes per primary
# ray and view measured (peak RSS of --rays 262,144 minus --rays 16,384, default scene; rays and
# reference results of three generations, device memory), rounded up. Time: whole command, timing
# mode, while_while, default scene, 66,304 rays on the project's 2-core machine (engine of
# e1b602a): 103 us per primary ray, 246 us per generation-3 ray (270 us at 263K rays); generation
# 2 taken as 3. Other kernels and scenes differ by a small factor, hence "rough".
BYTES_PER_RAY = 400
SECONDS_PER_RAY = {1: 1.0e-4, 2: 2.7e-4, 3: 2.7e-4}
LONG_RUN_S = 600.0  # announce runs estimated to take longer


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation now (Linux MemAvailable), else None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def estimate_run(rays_per_view: int, views: int, generation: int) -> tuple[int, float]:
    """(bytes of memory, seconds) a run of `views` x `rays_per_view` primary rays needs, roughly."""
    rays = rays_per_view * views
    return rays * BYTES_PER_RAY, rays * SECONDS_PER_RAY[generation]


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1e3:.1f} kB"


def check_resources(rays_per_view: int, views: int, generation: int, option: str) -> None:
    """Refuse a run whose memory estimate exceeds the available memory; announce a long one."""
    need, seconds = estimate_run(rays_per_view, views, generation)
    have = available_memory()
    if have is not None and need > have:
        raise ValueError(f"{option}: {rays_per_view:,} rays x {views} view(s) needs about {_bytes(need)} of memory "
                         f"(about {BYTES_PER_RAY} bytes per ray and view), {_bytes(have)} is available; "
                         f"use fewer rays or views")
    if seconds > LONG_RUN_S:
        print(f"simt-sim run: note: {rays_per_view * views:,} rays of generation {generation}: rough estimate "
              f"{seconds / 60:.0f} min ({SECONDS_PER_RAY[generation] * 1e3:.2f} ms per ray measured on the default "
              f"scene, one core)", file=sys.stderr)


def output_file(path: str, option: str, suffix: str = "") -> str:
    """The file name that will be written (numpy adds `suffix` when it is missing), checked to be
    writable now, before any work: its directory exists, is a directory, and takes a new file."""
    for p in (Path(path), Path(path if not suffix or path.endswith(suffix) else path + suffix)):
        if p.is_dir():
            raise ValueError(f"{option}: {p} is a directory (give a file name)")
    parent = p.parent
    if not parent.exists():
        raise ValueError(f"{option}: directory {parent} does not exist")
    _check_writable_dir(parent, option)
    return str(p)


def output_dir(path: str, option: str) -> str:
    """A directory that will be created (if needed) and written to, checked now."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option}: {p} is not a directory")
    existing = p
    while not existing.exists():
        existing = existing.parent
    _check_writable_dir(existing, option)
    return str(p)


def _check_writable_dir(d: Path, option: str) -> None:
    if not d.is_dir():
        raise ValueError(f"{option}: {d} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError as e:
        raise ValueError(f"{option}: cannot write in {d}: {e.strerror or e}") from None


def _cmd_run(args) -> int:
    from tqdm import tqdm

    from simt_sim.config import preset
    from traversal_programs import depth_first as DF
    from traversal_programs.study import KERNEL_NAMES, image_size, prepare, run_kernel

    # every check before any work: names, output path, memory
    kernel = {k.lower(): k for k in KERNEL_NAMES}.get(args.kernel.lower())
    if kernel is None:
        raise ValueError(f"unknown kernel {args.kernel!r}; choose one of {KERNEL_NAMES}")
    args.kernel = kernel
    config = preset(args.gpu)
    hits_file = output_file(args.save_hits, "--save-hits", ".npz") if args.save_hits else None
    width, height = (args.width, args.height) if args.width else image_size(args.rays)
    check_resources(width * height, args.views, args.generation, "--width/--height" if args.width else "--rays")
    t0 = time.perf_counter()
    with tqdm(total=2 + args.views, desc="simt-sim run", unit="step", disable=args.quiet or args.json,
              file=sys.stderr) as bar:
        bar.set_postfix_str("scene, BVH, rays, reference")
        work = prepare(args.scene, width, height, args.views, args.seed, args.sampling)
        bar.update(2)
        bar.set_postfix_str(f"simulating {args.kernel}")
        res = run_kernel(work, args.kernel, config, args.generation, timing=not args.functional, progress=bar,
                         packet_size=args.packet_size)
    runs = res.pop("_runs")
    res["wall_s_total"] = time.perf_counter() - t0
    if hits_file:
        _save_hits(hits_file, work, args.generation, runs)
        res["hits_file"] = hits_file
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "config"} | {"config": res["config"]}, indent=1))
        return 0
    if args.kernel in DF.KERNELS:
        desc = DF.KERNELS[args.kernel].description
    elif "breadth_first" in res:
        bf = res["breadth_first"]
        desc = (f"breadth-first packet tracing (Garanzha & Loop 2010), packets of {bf['packet_size']} rays, "
                + ("per-ray leaf culling and early exit" if bf["ray_cull"] else "every ray tests every listed leaf"))
    else:
        desc = "batch tracing: leaf collection, compaction, intersection kernels looped by the host" + \
            {"batch": "", "batch_warp": "; persistent leaf collection refilled per warp",
             "batch_25": "; leaf collection with dynamic fetch below 25% active lanes",
             "batch_50": "; leaf collection with dynamic fetch below 50% active lanes"}[args.kernel]
    print(format_run(res, desc, work))
    if "breadth_first" in res:
        print(format_breadth_first(res["breadth_first"]))
    return 0


def _save_hits(path: str, work, generation: int, runs) -> None:
    """Rays and hits of every view that has rays of the generation (`runs` holds one run per
    such view, in view order), with triangle ids as indices of the input mesh's faces, and per
    ray its view and pixel. Every array has one entry per ray."""
    gens = [(v, work.rays(v, generation)) for v in range(len(work.cameras)) if work.rays(v, generation).n_rays]
    if [g.n_rays for _, g in gens] != [len(r.t) for r in runs]:
        raise RuntimeError(f"internal error: runs {[len(r.t) for r in runs]} do not match the views' rays "
                           f"{[g.n_rays for _, g in gens]}")
    rays = np.concatenate([g.rays for _, g in gens])
    t = np.concatenate([r.t for r in runs])
    tri = np.concatenate([r.tri for r in runs])
    face = np.where(tri >= 0, work.scene.source_face[np.maximum(tri, 0)], -1)
    np.savez_compressed(path, origins=rays[:, 0:3], directions=rays[:, 4:7], tmin=rays[:, 3], tmax=rays[:, 7],
                        t=np.where(tri >= 0, t, np.inf).astype(np.float32), face=face.astype(np.int64),
                        view=np.concatenate([np.full(g.n_rays, v, np.int32) for v, g in gens]),
                        pixel=np.concatenate([g.pixel for _, g in gens]),
                        scene=np.array(work.scene.source or work.scene.name))


def format_run(res: dict, description: str, work) -> str:
    """The table of one run; a functional-only run (res["mode"]) prints no timing figures."""
    e = res["simt_efficiency"]
    timing = res["mode"] == "timing"
    lines = [
        f"simulated {res['rays']:,} rays (generation {res['generation']}, {res['views']} view(s) of "
        f"{res['width']}x{res['height']}) of scene {res['scene']} ({work.scene.n_triangles:,} triangles, "
        f"{work.bvh.n_inner:,} inner nodes) with kernel {res['kernel']} ({description}) on {res['gpu']}",
        "mode: timing (cycle-level model)" if timing else
        "mode: functional only (no timing model: cycles, time, replays, caches and DRAM are not simulated, "
        "so none are shown)",
        "hits: validated against the reference traversal (every ray, same triangle and t)",
        "",
        f"  {'SIMT efficiency T (traversal)':34s} {e['traversal']:8.3f}",
        f"  {'SIMT efficiency I (intersection)':34s} {e['intersection']:8.3f}",
        f"  {'warp execution efficiency K':34s} {e['kernel']:8.3f}",
        f"  {'warp instructions':34s} {res['warp_insts']:>12,}",
    ]
    if timing:
        lines += [
            f"  {'issue slots (incl. replays)':34s} {res['issue_slots']:>12,}",
            f"  {'replays':34s} {res['replays']:>12,}  ({res['replays'] / max(1, res['warp_insts']):.3f} per instruction)",
            f"  {'L1 / read-only / L2 hit rate':34s} {res['l1_hit_rate']:8.3f} / {res['ro_hit_rate']:.3f} / {res['l2_hit_rate']:.3f}",
            f"  {'DRAM traffic, utilization':34s} {res['dram_bytes'] / 1e6:8.2f} MB, {res['dram_utilization']:.3f}",
            f"  {'cycles (sum over views)':34s} {res['cycles']:>12,}",
            f"  {'simulated performance':34s} {res['mrays_per_s']:8.1f} Mrays/s",
        ]
    lines += [
        f"  {'registers / occupancy':34s} {res['registers']:8d} / {res['occupancy']:.2f}"
        + ("" if timing else " (theoretical)"),
        "",
        f"simulator: {res['simulator_wall_s']:.2f} s in the cycle loop, {res['wall_s_total']:.2f} s in total",
    ]
    return "\n".join(lines)


def format_breadth_first(bf: dict) -> str:
    """Per-stage table and over-fetching measures of a breadth-first run (study.run_kernel's record)."""
    lines = ["", f"breadth-first stages ({bf['packets']:,} packets, {bf['runs']:,} hash runs, "
                 f"{max(bf['levels_per_view'])} BVH levels):",
             f"  {'stage':13s} {'launches':>8s} {'cycles':>12s} {'share':>6s} {'warp insts':>12s} {'SIMT eff':>8s} "
             f"{'issue slots':>12s} {'replays':>10s} {'L2 acc.':>9s} {'DRAM MB':>8s}"]
    for st, d in bf["stages"].items():
        lines.append(f"  {st:13s} {d['launches']:8d} {d['cycles']:12,} {d['cycle_share']:6.1%} {d['warp_insts']:12,} "
                     f"{d['simt_efficiency']:8.3f} {d['issue_slots']:12,} {d['replays']:10,} {d['l2_accesses']:9,} "
                     f"{(d['dram_read_bytes'] + d['dram_write_bytes']) / 1e6:8.2f}")
    m = bf["overfetch"]
    lines += ["", "over-fetching (per ray; depth-first = the reference traversal of the same rays):",
              f"  {'inner nodes fetched':34s} {m['bf_inner_per_ray']:10.1f}  depth-first {m['df_inner_per_ray']:8.1f}  "
              f"({m.get('overfetch_inner', 0):.1f}x; {m['pair_visits_per_packet']:.1f} per packet)",
              f"  {'leaves in the packet lists':34s} {m['bf_leaves_listed_per_ray']:10.1f}  depth-first "
              f"{m['df_leaves_per_ray']:8.2f}  ({m.get('overfetch_leaves_listed', 0):.1f}x)",
              f"  {'leaves looked at by the ray':34s} {m['bf_leaves_visited_per_ray']:10.1f}  "
              f"({m.get('overfetch_leaves_visited', 0):.1f}x)",
              f"  {'leaves whose triangles it tested':34s} {m['bf_leaves_tested_per_ray']:10.2f}",
              f"  {'ray-triangle tests':34s} {m['bf_tri_tests_per_ray']:10.2f}  depth-first "
              f"{m['df_tri_tests_per_ray']:8.2f}  ({m.get('overfetch_tri_tests', 0):.2f}x)",
              f"  {'redundant tests (beyond candidates)':34s} {m['bf_redundant_tri_share']:10.1%}  depth-first "
              f"{m['df_redundant_tri_share']:8.1%}  (candidate set: {m['candidate_tris_per_ray']:.2f} triangles)"]
    return "\n".join(lines)


def _cmd_bench(args) -> int:
    from simt_sim.bench import format_bench, run_bench

    r = run_bench(args.gpu, args.blocks, args.threads, gather=args.gather)
    if not args.synthetic_only:
        from experiments.bench_engine import format_real_work, real_work_bench
        r["real_work"] = real_work_bench()
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(format_bench(r))
        if "real_work" in r:
            print(format_real_work(r["real_work"]))
    return 0


def _cmd_kernels(args) -> int:
    from traversal_programs import depth_first as DF

    from traversal_programs import batch as BT

    for name, spec in DF.KERNELS.items():
        prog = DF.build_kernel(spec)
        print(f"{name:20s} {len(prog):4d} instructions, {prog.n_regs:3d} registers   {spec.description}")
    for phase, prog in BT.programs().items():
        print(f"batch/{phase:14s} {len(prog):4d} instructions, {prog.n_regs:3d} registers   batch tracing: {phase} kernel")
    for variant in ("warp", "25", "50"):
        prog = BT.programs(variant)["collect"]
        print(f"batch_{variant + '/collect':14s} {len(prog):4d} instructions, {prog.n_regs:3d} registers   "
              f"persistent leaf collection ({'per warp' if variant == 'warp' else 'dynamic fetch below ' + variant + '%'})")
    from traversal_programs import breadth_first as BF

    for variant in BF.VARIANTS:
        for phase, prog in BF.programs(variant).items():
            if variant == "breadth_first" or phase == "intersect":
                print(f"{variant + '/' + phase:28s} {len(prog):4d} instructions, {prog.n_regs:3d} registers")
    counts = DF.instruction_counts()
    print(f"\ninner-node step: {counts['inner_node_step']} instructions (SASS-level kernels: about 40-50); "
          f"leaf with one full ray-triangle test: {counts['leaf_with_one_triangle_test']} (about 30-35 per test)")
    return 0


def _cmd_reproduce(args) -> int:
    from experiments import reproduce

    output_dir(args.results, "--results")
    reproduce.select(args.only)  # unknown names: an error now, not after planning
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0: no cluster, run in this process), got {args.workers}")
    return reproduce.main(full=args.full, only=args.only, results=args.results, workers=args.workers,
                          scheduler=args.scheduler, progress=not args.quiet)


def _int_at_least(lo: int, hi: int | None = None):
    """An argparse type: an integer in lo..hi (argparse's message then names the option)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be {lo}..{hi}, got {value}" if hi is not None else
                                             f"must be >= {lo}, got {value}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    from traversal_programs.scenes import MAX_AUTO_VIEWS

    p = argparse.ArgumentParser(prog="simt-sim", description="Cycle-level SIMT GPU simulator for ray traversal")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate one traversal kernel on a scene and print its statistics")
    r.add_argument("--scene", default="default", help="path to a mesh, 'default', 'sibenik', 'conference' or 'museum'")
    r.add_argument("--kernel", default="while_while", help="traversal kernel (see `simt-sim kernels`; any case)")
    r.add_argument("--gpu", default="GTX680", help="GPU preset: GT540M, GTX590, GTX680, H100, H200")
    r.add_argument("--generation", type=int, default=1, choices=(1, 2, 3), help="ray generation (1 = primary)")
    r.add_argument("--rays", type=_int_at_least(1), default=16384, help="primary rays (pixels) per view")
    r.add_argument("--width", type=_int_at_least(1), default=None, help="image width (overrides --rays, with --height)")
    r.add_argument("--height", type=_int_at_least(1), default=None)
    r.add_argument("--views", type=_int_at_least(1, MAX_AUTO_VIEWS), default=1,
                   help=f"camera views to average over (1..{MAX_AUTO_VIEWS})")
    r.add_argument("--seed", type=_int_at_least(0), default=1)
    r.add_argument("--sampling", default="uniform", choices=("uniform", "cosine"))
    r.add_argument("--packet-size", type=int, default=None, metavar="P",
                   help="rays per packet of the breadth-first kernels (multiple of 32, 32..256; default 32)")
    r.add_argument("--functional", action="store_true", help="functional-only mode (no timing)")
    r.add_argument("--json", action="store_true", help="print the results as JSON")
    r.add_argument("--save-hits", metavar="FILE.npz", help="write rays and hits (faces of the input mesh)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    b = sub.add_parser("bench", help="simulator speed on a fixed workload")
    b.add_argument("--gpu", default="GTX590")
    b.add_argument("--blocks", type=int, default=480)
    b.add_argument("--threads", type=int, default=256)
    b.add_argument("--gather", action="store_true", help="random-gather loads (worst case for the model)")
    b.add_argument("--synthetic-only", action="store_true",
                   help="skip the real-work benchmarks (speculative_1 on Sibenik, while_while filling an H100)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_cmd_bench)
    k = sub.add_parser("kernels", help="list the traversal kernels and their sizes")
    k.set_defaults(func=_cmd_kernels)
    rp = sub.add_parser("reproduce", help="run every experiment (resumable) and plot the results")
    rp.add_argument("--full", action="store_true", help="the study's size (slow)")
    rp.add_argument("--only", nargs="+", help="experiment names to run (at least one)")
    rp.add_argument("--results", default="results", help="results directory")
    rp.add_argument("--workers", type=int, default=None,
                    help="worker processes of the LocalCluster (default: one per core, or $SIMT_SIM_JOBS; "
                         "0: no cluster, every task in this process)")
    rp.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                    help="run the tasks on a running Dask cluster (`dask scheduler`, `dask worker`) instead")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.set_defaults(func=_cmd_reproduce)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run" and args.height and not args.width or args.command == "run" and args.width and not args.height:
        print("simt-sim run: give both --width and --height", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except (ValueError, OSError) as e:  # bad scene, kernel, preset, config: a clear message, no traceback
        print(f"simt-sim {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
