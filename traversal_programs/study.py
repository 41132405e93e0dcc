"""Workloads and validated kernel runs for the study: scene -> BVH -> camera views -> ray
generations (with their reference hits) -> a simulated kernel per view -> hits checked against
the reference -> metrics summed over views.

A view can run on its own (`prepare_view`, `run_kernel_view` -> `ViewRun`) and views are summed
afterwards (`summarize_views`): that is how a sweep runs one task per (configuration, view) on
a Dask cluster (experiments/sweep.py) and gets the same metrics as `run_kernel`.

A run is only reported when every ray's hit equals the reference (same triangle and the same
t bits for hits): `run_kernel` raises `ValidationError` otherwise.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from simt_sim.config import GPUConfig
from simt_sim.device import Device

from . import batch as BT
from . import breadth_first as BF
from . import depth_first as DF
from .bvh import build_bvh
from .rays import ray_generations
from .reference import triangle_test
from .scenes import camera_views, load_scene


BATCH_KERNELS = {"batch": "plain", "batch_warp": "warp", "batch_25": "25", "batch_50": "50"}
KERNEL_NAMES = list(DF.KERNELS) + list(BATCH_KERNELS) + list(BF.VARIANTS)


class ValidationError(AssertionError):
    """A simulated kernel's hits differ from the reference traversal's."""


@dataclass(frozen=True)
class Workload:
    scene_name: str
    scene: object
    bvh: object
    cameras: tuple
    width: int
    height: int
    seed: int
    generations: tuple  # per view: tuple of RayGeneration (1..3)
    view_ids: tuple = ()  # a subset of the views (prepare_view): their indices among all views

    def rays(self, view: int, generation: int):
        return self.generations[view][generation - 1]

    def n_rays(self, generation: int) -> int:
        return sum(self.rays(v, generation).n_rays for v in range(len(self.cameras)))


def image_size(n_rays: int) -> tuple[int, int]:
    """A 4:3 image with at least n_rays pixels, width a multiple of 8 and height of 4 (so that
    Morton-ordered warps cover whole 8x4 tiles)."""
    if n_rays < 1:
        raise ValueError(f"need at least one ray, got {n_rays}")
    w = max(8, int(math.ceil(math.sqrt(n_rays * 4 / 3) / 8)) * 8)
    h = max(4, int(math.ceil(n_rays / w / 4)) * 4)
    return w, h


@functools.lru_cache(maxsize=4)
def scene_and_bvh(scene_spec: str = "default"):
    """(Scene, GPUBVH) of a named scene or mesh path, loaded and built once per process.

    Every workload of a scene shares them, whatever its size or seed (on the 1.47M-triangle
    museum that saves ~3 s and ~190 MB per extra workload), so callers must not modify them
    (the Scene's arrays are read-only; the BVH's are uploaded, never written). Four entries hold
    the default scene and all three shared scenes.
    """
    scene = load_scene(scene_spec)
    return scene, build_bvh(scene)


@functools.lru_cache(maxsize=8)
def prepare(scene_spec: str = "default", width: int = 128, height: int = 96, n_views: int = 1, seed: int = 1,
            sampling: str = "uniform") -> Workload:
    """Load the scene, build the BVH (both cached: `scene_and_bvh`), choose views, trace
    generations 1..3 with the reference."""
    scene, bvh = scene_and_bvh(scene_spec)
    cams = tuple(camera_views(scene, n_views, bvh=bvh))
    gens = tuple(tuple(ray_generations(scene, bvh, cam, width, height, seed=seed + 1000 * v, sampling=sampling))
                 for v, cam in enumerate(cams))
    return Workload(scene.name, scene, bvh, cams, width, height, seed, gens)


@functools.lru_cache(maxsize=6)
def prepare_view(scene_spec: str, width: int, height: int, n_views: int, view: int, seed: int = 1,
                 sampling: str = "uniform") -> Workload:
    """View `view` of `prepare(scene_spec, width, height, n_views, seed, sampling)` alone: the
    same camera (chosen among n_views) and the same rays and reference hits, without tracing the
    other views (one sweep task = one view)."""
    if not 0 <= view < n_views:
        raise ValueError(f"view {view} out of range for {n_views} views")
    scene, bvh = scene_and_bvh(scene_spec)
    cam = camera_views(scene, n_views, bvh=bvh)[view]
    gens = tuple(ray_generations(scene, bvh, cam, width, height, seed=seed + 1000 * view, sampling=sampling))
    return Workload(scene.name, scene, bvh, (cam,), width, height, seed, (gens,), (view,))


# A ray whose hit differs from the reference's is accepted as a *near tie* (the run is reported,
# flagged `validated: false`) only when the kernel's triangle is really hit (float64 ray-triangle
# test, barycentric slack NEAR_TIE_BARY_EPS) at most a rounding bound closer than the reference's
# hit: NEAR_TIE_REL_T relative, plus the slab test's absolute rounding. That rounding is why ties
# exist at all: the box test's addend -o/d is rounded once (2^-24 relative), an absolute error of
# 2^-24 |o_k / d_k| that does not shrink with t, so for a short ray far from the scene's origin
# (generation 3: |o/d| ~ 100 at t ~ 0.005 on Sibenik) a leaf's computed entry can exceed a hit
# that lies in the leaf by more than EXIT_SCALE's 2^-17 covers; which of two nearly coplanar
# triangles such a ray reports then depends on the order leaves are visited (speculative,
# dynamic-fetch and batch kernels visit them in other orders than the reference).
NEAR_TIE_REL_T = 1e-5
NEAR_TIE_BARY_EPS = 1e-4
NEAR_TIE_SLAB_ULPS = 4  # roundings of -o/d allowed (one per slab, plus the fma's: 2 suffice; 4 for slack)
# ... but never more than 0.1% of t: a nearly axis-parallel ray has a huge |o_k / d_k| on that axis
# (1/d clamps at 2^80) and a reference that missed a hit by more than this would be broken.
NEAR_TIE_MAX_REL_T = 1e-3


def slab_rounding_bound(ray: np.ndarray) -> float:
    """Absolute rounding of a box entry for `ray` (a 8-float ray record): NEAR_TIE_SLAB_ULPS x
    2^-24 x max_k |o_k / d_k|, with 1/d clamped at 2^80 as the kernels and the reference do."""
    o = ray[0:3].astype(np.float64)
    d = ray[4:7].astype(np.float64)
    d = np.where(np.abs(d) > 2.0 ** -80, d, np.copysign(2.0 ** -80, d))
    return float(NEAR_TIE_SLAB_ULPS * 2.0 ** -24 * np.max(np.abs(o / d)))


def _ray_triangle_t(orig, direc, v0, v1, v2):
    """Float64 Moeller-Trumbore: (t, u, v) of the ray's plane hit, or None if parallel."""
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(direc, e2)
    det = float(np.dot(e1, p))
    if det == 0.0:
        return None
    s = orig - v0
    u = float(np.dot(s, p)) / det
    q = np.cross(s, e1)
    v = float(np.dot(direc, q)) / det
    t = float(np.dot(e2, q)) / det
    return t, u, v


def near_tie(scene, rays, i: int, kernel_t: float, kernel_tri: int, ref_t: float, ref_tri: int,
             bvh=None) -> dict | None:
    """Describe mismatch `i` if it is a near tie, else None. A near tie: the kernel's triangle is
    really hit (float64 test, barycentric slack NEAR_TIE_BARY_EPS, t within the bound), closer
    than the reference's hit by at most NEAR_TIE_REL_T relative plus `slab_rounding_bound` (two
    nearly coplanar triangles, the reference having culled the other's leaf by its rounded box
    entry), and, given the BVH, the reference's own float32 triangle test of that triangle
    accepts it at exactly the kernel's t (`reference.triangle_test`): the kernel reports what the
    reference would have, had it visited that leaf."""
    if kernel_tri < 0 or ref_tri < 0 or not kernel_t <= ref_t:
        return None
    bound = min(NEAR_TIE_REL_T * abs(ref_t) + slab_rounding_bound(rays[i]), NEAR_TIE_MAX_REL_T * abs(ref_t))
    if ref_t - kernel_t > bound:
        return None
    v = scene.vertices[scene.faces[kernel_tri]].astype(np.float64)
    r = _ray_triangle_t(rays[i, 0:3].astype(np.float64), rays[i, 4:7].astype(np.float64), v[0], v[1], v[2])
    if r is None:
        return None
    t, a, b = r
    eps = NEAR_TIE_BARY_EPS
    # the float32 Woop test's t carries the same absolute rounding as the slab test (the
    # transformed origin), hence the same bound here
    if not (a >= -eps and b >= -eps and a + b <= 1 + eps and abs(t - kernel_t) <= bound):
        return None
    if bvh is not None:
        if not any(hit and t32 == np.float32(kernel_t) for t32, hit in triangle_test(bvh, rays[i], kernel_tri)):
            return None
    ulps = int(np.float32(ref_t).view(np.int32)) - int(np.float32(kernel_t).view(np.int32))
    return {"ray": int(i), "kernel_t": float(kernel_t), "kernel_tri": int(kernel_tri), "reference_t": float(ref_t),
            "reference_tri": int(ref_tri), "ulps_closer": ulps, "bound": bound}


def check_hits(run, gen, where: str) -> None:
    """Raise ValidationError unless every ray's hit equals the reference's (triangle and t bits)."""
    ref = gen.reference
    bad = np.flatnonzero(run.tri != ref.tri)
    hit = ref.tri >= 0
    t_bad = np.flatnonzero(hit & (run.t.view(np.uint32) != ref.t.view(np.uint32)))
    if len(bad) or len(t_bad):
        i = int(bad[0]) if len(bad) else int(t_bad[0])
        raise ValidationError(
            f"{where}: {len(bad)} rays hit a different triangle and {len(t_bad)} a different t than the "
            f"reference; first ray {i}: kernel (t={run.t[i]}, tri={run.tri[i]}), "
            f"reference (t={ref.t[i]}, tri={ref.tri[i]})")


def check_hits_or_ties(run, gen, where: str, scene, bvh, view: int) -> list:
    """`check_hits`, except that mismatches which are all near ties (`near_tie`) are returned
    (each with its `view`) instead of raised; any other mismatch raises ValidationError."""
    try:
        check_hits(run, gen, where)
        return []
    except ValidationError:
        ref = gen.reference
        bad = np.flatnonzero((run.tri != ref.tri) | ((ref.tri >= 0) & (run.t.view(np.uint32) != ref.t.view(np.uint32))))
        ties = []
        for i in bad:
            tie = near_tie(scene, gen.rays, int(i), float(run.t[i]), int(run.tri[i]), float(ref.t[i]), int(ref.tri[i]),
                           bvh)
            if tie is None:
                raise
            ties.append(dict(tie, view=view))
        return ties


def validation_summary(ties: list, n_rays: int) -> dict:
    """A record's `validation` entry from its views' near ties (none: exact)."""
    if not ties:
        return {"status": "exact"}
    return {"status": "near_tie", "mismatches": ties,
            "note": f"{len(ties)} of {n_rays} rays hit a triangle at most "
                    f"{max(t['ulps_closer'] for t in ties)} ulps closer than the reference's, within the "
                    f"box test's rounding (near ties; every other ray matches bit for bit)"}


@dataclass
class ViewRun:
    """What one camera view contributes to a configuration: the statistics of every launch, in
    order, and the view's sizes. Picklable and free of hits and device memory, so that a sweep
    worker can send it to the client, which sums views with `summarize_views` (counters summed
    before dividing: the record does not depend on how the views were split over processes).
    `run` holds the program's run (hits) in-process and is dropped before sending."""
    view: int  # view index in the workload's list of camera views (not the position in a subset)
    scene_name: str
    width: int
    height: int
    seed: int
    rays: int
    stats: list  # KernelStats of every launch of this view
    registers: int
    instructions: int
    grid: int = 0  # depth-first launch grid (blocks) and block size; 0 for batch tracing
    block: int = 0
    phases: dict = field(default_factory=dict)  # batch tracing: cycles per phase
    passes: int | None = None  # batch tracing: host passes
    pass_info: list = field(default_factory=list)  # batch tracing: per pass (batch.BatchRun.pass_info + SIMT)
    ties: list = field(default_factory=list)  # near-tie mismatches (experiments.common.run_validated)
    breadth_first: dict | None = None  # breadth-first: over-fetching counts of the view (BF.view_counts)
    packet_size: int | None = None
    run: object = None

    def portable(self) -> "ViewRun":
        """A copy without the in-process run (what a worker sends back)."""
        return dataclasses.replace(self, run=None)


@dataclass(frozen=True)
class WorkloadInfo:
    """What `summarize` reads of a workload, for views that ran elsewhere."""
    scene_name: str
    width: int
    height: int
    seed: int
    rays_total: int

    def n_rays(self, generation: int) -> int:
        return self.rays_total


@dataclass(frozen=True)
class ProgramSize:
    """What `summarize` reads of a program (registers, instructions), for views that ran elsewhere."""
    n_regs: int
    n_instructions: int

    def __len__(self) -> int:
        return self.n_instructions


def kernel_program(kernel: str):
    """The program `run_kernel` launches for `kernel` (batch tracing: its leaf-collection kernel)."""
    if kernel not in KERNEL_NAMES:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {KERNEL_NAMES}")
    if kernel in BF.VARIANTS:
        return BF.programs(kernel)["level_test"]
    return BT.programs(BATCH_KERNELS[kernel])["collect"] if kernel in BATCH_KERNELS else DF.build_kernel(kernel)


def run_kernel_view(work: Workload, v: int, kernel: str, config: GPUConfig, generation: int, timing: bool = True,
                    keep_per_warp: bool = False, prog=None, packet_size: int | None = None,
                    packet_sample: int | None = None) -> ViewRun | None:
    """Simulate `kernel` on view `v` (position in `work.cameras`) for one generation and validate
    its hits; None when the view has no rays of that generation."""
    if generation not in (1, 2, 3):
        raise ValueError(f"generation must be 1, 2 or 3, got {generation}")
    prog = prog or kernel_program(kernel)
    gen = work.rays(v, generation)
    if gen.n_rays == 0:
        return None
    view = work.view_ids[v] if work.view_ids else v
    dev = Device(config, timing=timing)
    vr = ViewRun(view, work.scene_name, work.width, work.height, work.seed, gen.n_rays, [], prog.n_regs, len(prog))
    if kernel in BATCH_KERNELS:
        run = BT.trace_batch(dev, work.bvh, gen.rays, collect=BATCH_KERNELS[kernel])
        for phase, st in run.launches:
            vr.phases[phase] = vr.phases.get(phase, 0) + st.cycles
        vr.stats, vr.passes = list(run.stats), run.passes
        vr.pass_info = [dict(info, traversal_simt=st.simt_efficiency("traversal"),
                             collect_simt=st.simt_efficiency("collect"), fetch_simt=st.simt_efficiency("fetch"),
                             traversal_warp_insts=st.region_total("traversal", "warp_insts"),
                             traversal_thread_insts=st.region_total("traversal", "thread_insts"),
                             collect_cycles=st.cycles)
                        for info, st in zip(run.pass_info, run.phase_stats("collect"))]
    elif kernel in BF.VARIANTS:
        packet_size = BF.check_packet_size(BF.DEFAULT_PACKET_SIZE if packet_size is None else packet_size)
        run = BF.trace_breadth_first(dev, work.bvh, gen.rays, packet_size=packet_size, variant=kernel,
                                     trace_packets=packet_sample)
        gen = BF.traced_generation(gen, run)
        for phase, _, st in run.launches:
            vr.phases[phase] = vr.phases.get(phase, 0) + st.cycles
        vr.stats = list(run.stats)
    else:
        run = DF.trace(dev, kernel, work.bvh, gen.rays, program=prog, keep_per_warp=keep_per_warp)
        vr.stats, vr.grid, vr.block = [run.stats], run.grid, run.block
    vr.ties = check_hits_or_ties(run, gen, f"{kernel} on {work.scene_name} view {view} generation {generation}",
                                 work.scene, work.bvh, view)
    if kernel in BF.VARIANTS:
        vr.breadth_first = BF.view_counts(run, work.bvh, gen)
        vr.packet_size = packet_size
    vr.run = run
    return vr


def summarize_views(kernel: str, config: GPUConfig, generation: int, views: list, prog=None) -> dict:
    """Metrics of a configuration from its views' runs (in view order): `summarize` over every
    launch of every view, plus the view count and, for batch tracing, cycles per phase and passes."""
    if not views:
        raise ValueError(f"generation {generation} has no rays in any view")
    first = views[0]
    info = WorkloadInfo(first.scene_name, first.width, first.height, first.seed, sum(v.rays for v in views))
    prog = prog or ProgramSize(first.registers, first.instructions)
    stats = [s for v in views for s in v.stats]
    res = summarize(info, kernel, config, generation, stats, prog) | {"views": len(views)}
    ties = [t for v in views for t in v.ties]
    if ties:  # exact runs keep the record as it was (no `validation` entry)
        res["validated"] = False
        res["validation"] = validation_summary(ties, res["rays"])
    if kernel in BATCH_KERNELS:
        phases = {}
        for v in views:
            for phase, cycles in v.phases.items():
                phases[phase] = phases.get(phase, 0) + cycles
        if res["mode"] == "timing":
            res["cycles_by_phase"] = phases
        res["passes"] = [v.passes for v in views]
        res["pass_info"] = [v.pass_info for v in views]  # per view, per pass: leaf collection in detail
    if kernel in BF.VARIANTS:
        phases = {}
        for v in views:
            for phase, cycles in v.phases.items():
                phases[phase] = phases.get(phase, 0) + cycles
        res["cycles_by_phase"] = phases
        res["breadth_first"] = BF.combine_views([v.breadth_first for v in views], views[0].packet_size, kernel)
        traced = res["breadth_first"]["traced_rays"]
        if traced != res["rays"]:  # a packet sample: rates per traced ray
            res["rays_in_generation"], res["rays"] = res["rays"], traced
            res["mrays_per_s"] = traced / res["time_s"] / 1e6 if res.get("time_s") else 0.0
    return res


def run_kernel(work: Workload, kernel: str, config: GPUConfig, generation: int, timing: bool = True,
               keep_per_warp: bool = False, progress=None, packet_size: int | None = None,
               packet_sample: int | None = None) -> dict:
    """Simulate `kernel` on every view of `work` for one generation; validate; sum metrics.
    packet_size: rays per packet of the breadth-first kernels (default BF.DEFAULT_PACKET_SIZE);
    packet_sample: breadth-first only, traverse and intersect this many packets per view (all
    rays are sorted and framed); the metrics then cover the traced rays ("rays")."""
    prog = kernel_program(kernel)
    if (packet_size is not None or packet_sample is not None) and kernel not in BF.VARIANTS:
        raise ValueError(f"a packet size applies only to the breadth-first kernels {list(BF.VARIANTS)}, not {kernel!r}")
    views = []
    for v in range(len(work.cameras)):
        vr = run_kernel_view(work, v, kernel, config, generation, timing, keep_per_warp, prog, packet_size,
                             packet_sample)
        if vr is None:
            continue
        views.append(vr)
        if progress is not None:
            progress.update(1)
    if not views:
        raise ValueError(f"generation {generation} has no rays on {work.scene_name}")
    return summarize_views(kernel, config, generation, views, prog) | {"_runs": [v.run for v in views]}


# What summarize reports only for timing runs: a functional-only run has no timing model.
TIMING_ONLY = ("issue_slots", "replays", "cycles", "time_s", "mrays_per_s", "l1_hit_rate", "ro_hit_rate",
               "l2_hit_rate", "dram_bytes", "dram_utilization")


def summarize(work: Workload, kernel: str, config: GPUConfig, generation: int, stats: list, prog) -> dict:
    """Metrics over all views: efficiencies from summed counters, Mrays/s from summed time.
    `mode` says "timing" or "functional"; functional results carry none of TIMING_ONLY."""
    modes = {s.timing for s in stats}
    if len(modes) != 1:
        raise ValueError("cannot summarize timing and functional-only launches together")
    def region_sum(region, counter):
        return sum(s.region_total(region, counter) for s in stats)

    def eff(region):
        wi = region_sum(region, "warp_insts")
        return region_sum(region, "thread_insts") / (32 * wi) if wi else 0.0

    warp_insts = sum(s.total("warp_insts") for s in stats)
    thread_insts = sum(s.total("thread_insts") for s in stats)
    time_s = sum(s.time_s for s in stats)
    n_rays = work.n_rays(generation)
    mem = {}
    for key in ("l1_accesses", "l1_hits", "ro_accesses", "ro_hits", "l2_accesses", "l2_hits", "dram_read_bytes",
                "dram_write_bytes"):
        mem[key] = int(sum(s.memory[key] for s in stats))

    def rate(h, a):
        return mem[h] / mem[a] if mem[a] else 0.0
    peak = config.dram_bytes_per_cycle * config.dram_mhz * 1e6
    timing = modes == {True}
    res = {
        "mode": "timing" if timing else "functional",
        "scene": work.scene_name, "kernel": kernel, "gpu": config.name, "generation": generation,
        "views": len(stats), "width": work.width, "height": work.height, "seed": work.seed, "rays": n_rays,
        "validated": True,
        "simt_efficiency": {"traversal": eff("traversal"), "intersection": eff("intersection"),
                            "fetch": eff("fetch"), "kernel": thread_insts / (32 * warp_insts) if warp_insts else 0.0},
        "warp_insts": warp_insts, "thread_insts": thread_insts,
        "warp_insts_by_region": {r: region_sum(r, "warp_insts") for r in ("traversal", "intersection", "fetch", "other")},
        "issue_slots": sum(s.total("issue_slots") for s in stats),
        "replays": sum(s.total("replays") for s in stats),
        "cycles": sum(s.cycles for s in stats), "time_s": time_s,
        "mrays_per_s": n_rays / time_s / 1e6 if time_s else 0.0,
        "l1_hit_rate": rate("l1_hits", "l1_accesses"), "ro_hit_rate": rate("ro_hits", "ro_accesses"),
        "l2_hit_rate": rate("l2_hits", "l2_accesses"),
        "dram_bytes": mem["dram_read_bytes"] + mem["dram_write_bytes"],
        "dram_utilization": (mem["dram_read_bytes"] + mem["dram_write_bytes"]) / time_s / peak if time_s else 0.0,
        "registers": prog.n_regs, "instructions": len(prog),
        "occupancy": stats[0].occupancy.get("theoretical_occupancy", 0.0),
        "simulator_wall_s": sum(s.engine.get("wall_s", 0.0) for s in stats),
        "config": config.to_dict(),
    }
    return res if timing else {k: v for k, v in res.items() if k not in TIMING_ONLY}
