"""Batch tracing (Schiffer & Fellner 2014): a multi-kernel tracer the host loops until every ray
has terminated. Per pass:

1. leaf collection: one thread per active ray continues its depth-first traversal (stack kept
   in a global array between passes) and, instead of intersecting, appends each leaf it reaches
   to its slice of the candidate buffer; it stops when the BVH is exhausted or the slice is full.
   Boxes are culled with the hit distance found by earlier passes.
2. compaction: still-active rays are compacted into consecutive slots of the next active list
   and rays that collected candidates into intersection tasks (index arrays only; ray data and
   stacks stay put), one atomic per warp (ballot, popc, lane rank).
3. intersection: one thread per task tests the triangles of its collected leaves and updates
   its ray's closest hit.

The candidate buffer is allocated once (`buffer_per_ray` entries per ray) and partitioned
equally among the active rays; the per-pass limit starts at `first_limit` and doubles each pass
(up to the equal share). Leaf collection variants: one thread per active ray ("plain"), or
persistent warps taking active-list slots from a counter, refilled when the whole warp is done
("warp") or, after any traversal step, when fewer than 25% / 50% of its lanes are still
collecting ("25" / "50": dynamic fetch). `BatchRun.pass_info` says per pass how many rays were
active, the limit, the leaves collected and how many rays filled their slice
(docs/programs.md, "Leaf collection").
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simt_sim.builder import KernelBuilder
from simt_sim.program import Program

from . import depth_first as DF
from .rays import validate_rays
from .reference import STACK_SENTINEL

STATE_WORDS = 4  # per ray: node, stack pointer (bytes), hit t (float bits), hit row


def _ray_for_slot(b: KernelBuilder, n_param: str, list_param: str):
    """i = global thread id; exit past n; returns (i, ray id at list[i])."""
    i = b.global_thread_id()
    with b.scope():
        b.exit(guard=b.isetp("ge", i, b.param(n_param)))
    ray = b.ld("global", b.imad(i, 4, b.param(list_param)))
    return i, ray


def _load_state(b, r, ray):
    addr = b.imad(ray, 4 * STATE_WORDS, b.param("state"))
    with b.scope():
        st = b.ld("global", addr, width=4)
        b.mov(st[0], out=r.node)
        b.mov(st[1], out=r.sp)
        b.mov(st[2], out=r.hit_t)
        b.mov(st[3], out=r.hit_row)
    return addr


def _load_ray(b, r, ray):
    with b.scope():
        addr = b.imad(ray, 32, b.param("rays"))
        b.ld("global", addr, width=4, out=r.ot)
        b.ld("global", addr, offset=16, width=4, out=r.dt)  # dt[3] (tmax) is replaced by the state's hit t
    DF.derive_ray_registers(b, r)  # -o for the triangle test, or 1/d and -o/d for the box test


# leaf-collection variant -> the box-load order of the CUDA port's inner step (cuobjdump of the cubin the
# device ran; depth_first.PORT_STEP_ORDERS, test_361)
PORT_LOAD_SCHEDULE = {"plain": "second_child_together", "warp": "second_child_xy_first",
                      "25": "second_child_first", "50": "second_child_first"}


def _collect_ray(b: KernelBuilder, two_operand_minmax: bool, schedule: str | None, port_ray_setup: bool = False):
    r = DF._Ray(b, 0, triangles=False, two_operand_minmax=two_operand_minmax, load_schedule=schedule)
    r.port_ray_setup = port_ray_setup  # 1/d as the port's SASS computes it (depth_first.derive_ray_registers)
    return r


def build_collect(two_operand_minmax: bool = False, port_schedule: bool = False, port_ray_setup: bool = False) -> Program:
    """Leaf collection, one thread per active ray; port_schedule: the inner step in the CUDA port's
    order (depth_first._port_inner_step with PORT_LOAD_SCHEDULE["plain"]; needs two_operand_minmax);
    port_ray_setup: the ray's 1/d as the port computes it."""
    b = KernelBuilder("batch_collect")
    b.declare_params("rays", "nodes", "state", "stacks", "n_rays", "active", "n_active", "cand", "slice",
                     "limit", "cand_count")
    with b.region("fetch"):
        nodes = b.param("nodes")
        r = _collect_ray(b, two_operand_minmax, PORT_LOAD_SCHEDULE["plain"] if port_schedule else None, port_ray_setup)
        cand = b.reg()
        r.stack_column = b.reg()
        with b.scope():  # the slot index and state address are recomputed at the end (registers)
            i, ray = _ray_for_slot(b, "n_active", "active")
            b.imad(b.imul(i, b.param("slice")), 4, b.param("cand"), out=cand)  # this slot's slice
            _load_ray(b, r, ray)
            _load_state(b, r, ray)
            b.imad(ray, 4, b.param("stacks"), out=r.stack_column)
        r.stack_space = "global"
        r.stack_stride = b.param("n_rays")
        limit = b.param("limit")
        count = b.mov(0)
    _collect_loop(b, r, nodes, cand, count, limit)
    with b.region("fetch"):
        i = b.global_thread_id()
        _store_collect_state(b, r, i, count)
    return b.build()


def _collect_loop(b: KernelBuilder, r, nodes, cand, count, limit, fetch_threshold: int = 0, drained=None):
    """Traverse, appending every leaf reached to the slice at `cand` at once, until the BVH is
    exhausted or `limit` leaves are collected; with a threshold, the warp leaves early when
    fewer lanes than that are still collecting (dynamic fetch).

    One loop of inner-node steps, each followed by the appends of the leaves it reached: a lane
    that reaches a leaf appends it and goes on traversing in the same step, so no lane waits
    for the others to reach a leaf (a while-while structure, traversal loop then leaf loop,
    made every lane that found a leaf idle until the whole warp had one: leaf collection's T
    was while-while's, below speculative traversal's; docs/programs.md "Leaf collection").
    The fetch check runs after every step, so dynamic fetch can refill lanes in the middle of
    a pass, not only between leaf rounds (with a per-pass limit of 2, a pass has about two);
    it stops once the warp found the active list used up (`drained` = 1), since leaving the
    loop then would only cost the fetch code at every step."""
    def append_leaves():  # the leaves at the top of the stack (one, mostly), while the slice has room
        with b.region("collect"):
            with b.while_(lambda: b.pand(b.isetp("lt", r.node, 0), b.isetp("lt", count, limit))):
                with b.scope():
                    b.st("global", b.imad(count, 4, cand), r.node)
                b.iadd(count, 1, out=count)
                DF._pop(b, r, r.node)

    append_leaves()  # a leaf this ray stopped at in the last pass (its slice was full)
    with b.region("traversal"):
        with b.while_(lambda: b.pand(b.usetp("lt", r.node, STACK_SENTINEL), b.isetp("lt", count, limit))):
            DF._inner_step(b, r, nodes)
            append_leaves()
            if fetch_threshold > 0:
                with b.region("fetch"), b.scope():
                    active = b.popc(b.ballot(b.pset(True)))
                    b.break_(guard=b.pand(b.isetp("lt", active, fetch_threshold), b.isetp("eq", drained, 0)))


def _store_collect_state(b: KernelBuilder, r, slot, count, guard=None):
    with b.scope():
        ray = b.ld("global", b.imad(slot, 4, b.param("active")), guard=guard)
        out = b.vreg(2)
        b.mov(r.node, out=out[0], guard=guard)
        b.mov(r.sp, out=out[1], guard=guard)
        b.st("global", b.imad(ray, 4 * STATE_WORDS, b.param("state")), out, guard=guard)
        b.st("global", b.imad(slot, 4, b.param("cand_count")), count, guard=guard)


def build_collect_persistent(fetch_threshold: int, two_operand_minmax: bool = False,
                             port_schedule: bool = False, port_ray_setup: bool = False) -> Program:
    """Leaf collection in persistent warps that take active-list slots from a global counter:
    fetch_threshold 0 refills a warp when its last lane finishes ("per warp"), k > 0 refills as
    soon as fewer than k lanes are still collecting (dynamic fetch, as in the study).
    port_schedule: the inner step in the CUDA port's order (PORT_LOAD_SCHEDULE)."""
    variant = next(v for v, th in COLLECT_VARIANTS.items() if th == fetch_threshold)
    b = KernelBuilder(f"batch_collect_fetch{fetch_threshold}")
    b.declare_params("rays", "nodes", "state", "stacks", "n_rays", "active", "n_active", "cand", "slice",
                     "limit", "cand_count", "counters")
    with b.region("fetch"):
        nodes = b.param("nodes")
        r = _collect_ray(b, two_operand_minmax, PORT_LOAD_SCHEDULE[variant] if port_schedule else None,
                         port_ray_setup)
        cand = b.reg()
        r.stack_column = b.reg()
        r.stack_space = "global"
        r.stack_stride = b.param("n_rays")
        limit = b.param("limit")
        slot = b.mov(-1)
        count = b.mov(0)
        drained = b.mov(0)  # 1 once this warp found the active list used up: no more refills
        b.mov(STACK_SENTINEL, out=r.node)  # every lane starts finished, with no slot
    with b.loop():
        with b.region("fetch"):
            with b.scope():
                fin = b.por(b.isetp("eq", r.node, STACK_SENTINEL), b.isetp("ge", count, limit))
                _store_collect_state(b, r, slot, count, guard=b.pand(fin, b.isetp("ge", slot, 0)))
                new_slot = _warp_append(b, fin, 8)
                b.mov(new_slot, out=slot, guard=fin)
                none_left = b.pand(fin, b.isetp("ge", slot, b.param("n_active")))
                b.mov(1, out=drained, guard=b.isetp("ne", b.ballot(none_left), 0))
                b.exit(guard=none_left)
                with b.if_(fin), b.scope():
                    ray = b.ld("global", b.imad(slot, 4, b.param("active")))
                    b.imad(b.imul(slot, b.param("slice")), 4, b.param("cand"), out=cand)
                    _load_ray(b, r, ray)
                    _load_state(b, r, ray)
                    b.imad(ray, 4, b.param("stacks"), out=r.stack_column)
                    b.mov(0, out=count)
        _collect_loop(b, r, nodes, cand, count, limit, fetch_threshold, drained)
    return b.build()


def _warp_append(b: KernelBuilder, cond, counter_offset: int):
    """Reserve one slot per lane where cond holds with one atomic per warp; returns the slot."""
    slot = b.reg()
    with b.scope():
        mask = b.ballot(cond)
        n = b.popc(mask)
        rank = b.popc(b.and_(mask, b.s2r("lanemask_lt")))
        leader = b.popc(b.isub(b.and_(mask, b.isub(0, mask)), 1))
        base = b.reg()
        is_leader = b.pand(cond, b.isetp("eq", rank, 0))
        b.atom("global", "add", b.param("counters"), n, offset=counter_offset, out=base, guard=is_leader)
        base = b.shfl_idx(base, leader)
        b.iadd(base, rank, out=slot)
    return slot


def build_compact() -> Program:
    b = KernelBuilder("batch_compact")
    b.declare_params("state", "active", "n_active", "cand_count", "next_active", "task_ray", "task_slot", "counters")
    with b.region("compact"):
        i, ray = _ray_for_slot(b, "n_active", "active")
        node = b.ld("global", b.imad(ray, 4 * STATE_WORDS, b.param("state")))
        count = b.ld("global", b.imad(i, 4, b.param("cand_count")))
        alive = b.isetp("ne", node, STACK_SENTINEL)
        slot = _warp_append(b, alive, 0)
        with b.scope():
            b.st("global", b.imad(slot, 4, b.param("next_active")), ray, guard=alive)
        has = b.isetp("gt", count, 0)
        task = _warp_append(b, has, 4)
        with b.scope():
            b.st("global", b.imad(task, 4, b.param("task_ray")), ray, guard=has)
            b.st("global", b.imad(task, 4, b.param("task_slot")), i, guard=has)
    return b.build()


def build_intersect(port_triangle_test: bool = False) -> Program:
    """Intersection, one thread per task; port_triangle_test: the ray-triangle test as the CUDA port's
    SASS runs it, with its per-triangle LDC of the triangle pointer (depth_first._intersect_leaf's
    "port_reloaded")."""
    b = KernelBuilder("batch_intersect")
    b.declare_params("rays", "tris", "state", "task_ray", "task_slot", "n_tasks", "cand", "slice", "cand_count")
    with b.region("fetch"):
        tris = b.param("tris")
        r = DF._Ray(b, 0, boxes=False)
        r.triangle_test = "port_reloaded" if port_triangle_test else "study"
        t = b.global_thread_id()
        with b.scope():
            b.exit(guard=b.isetp("ge", t, b.param("n_tasks")))
        ray = b.ld("global", b.imad(t, 4, b.param("task_ray")))
        slot = b.ld("global", b.imad(t, 4, b.param("task_slot")))
        _load_ray(b, r, ray)
        state_addr = _load_state(b, r, ray)
        n = b.ld("global", b.imad(slot, 4, b.param("cand_count")))
        cand = b.imad(b.imul(slot, b.param("slice")), 4, b.param("cand"))
        k = b.mov(0)
    with b.region("intersection"):
        with b.while_(lambda: b.isetp("lt", k, n)):
            with b.scope():
                leaf = b.ld("global", b.imad(k, 4, cand))
                DF._intersect_leaf(b, r, leaf, tris)
            b.iadd(k, 1, out=k)
    with b.region("fetch"):
        out = b.vreg(2)
        b.mov(r.hit_t, out=out[0])
        b.mov(r.hit_row, out=out[1])
        b.st("global", state_addr, out, offset=8)
    return b.build()


@dataclass
class BatchRun:
    kernel: str
    t: np.ndarray
    tri: np.ndarray
    launches: list = field(default_factory=list)  # (phase, KernelStats)
    passes: int = 0
    limits: list = field(default_factory=list)
    # per pass: rays active at its start, the per-pass limit, leaves collected, rays whose slice
    # filled up, rays still active after it, intersection tasks (analysis of leaf collection)
    pass_info: list = field(default_factory=list)

    @property
    def stats(self):
        return [s for _, s in self.launches]

    def phase_stats(self, phase: str) -> list:
        return [s for p, s in self.launches if p == phase]


PROGRAMS: dict = {}
# leaf-collection variants: plain (one thread per active ray), persistent per warp, dynamic fetch
COLLECT_VARIANTS = {"plain": None, "warp": 0, "25": 8, "50": 16}


def program_key(collect: str = "plain", two_operand_minmax: bool = False, port_schedule: bool = False,
                port_triangle_test: bool = False, port_ray_setup: bool = False) -> tuple:
    """The PROGRAMS key of a variant's programs (programs()); port_ray_setup is in it only when set,
    so that the keys from before it existed still name the same programs."""
    return (collect, two_operand_minmax, port_schedule, port_triangle_test) + ((True,) if port_ray_setup else ())


def programs(collect: str = "plain", two_operand_minmax: bool = False, port_schedule: bool = False,
             port_triangle_test: bool = False, port_ray_setup: bool = False) -> dict:
    """The three programs of a leaf-collection variant, built once (PROGRAMS, keyed by program_key): the
    min/max form, the port's step order and its triangle test of depth_first.build_kernel; port_ray_setup:
    the collection's 1/d as the port computes it; the port's forms need the two-operand form."""
    if collect not in COLLECT_VARIANTS:
        raise ValueError(f"unknown leaf-collection variant {collect!r}; choose one of {list(COLLECT_VARIANTS)}")
    if (port_schedule or port_triangle_test or port_ray_setup) and not two_operand_minmax:
        raise ValueError("the port's step order, triangle test and ray setup (port_schedule, port_triangle_test, "
                         "port_ray_setup) need two_operand_minmax")
    k = program_key(collect, two_operand_minmax, port_schedule, port_triangle_test, port_ray_setup)
    if k not in PROGRAMS:
        th = COLLECT_VARIANTS[collect]
        plain = PROGRAMS.get(("plain", False, False, False), {})  # compaction and intersection have no slab test
        PROGRAMS[k] = dict(collect=build_collect(two_operand_minmax, port_schedule, port_ray_setup) if th is None
                           else build_collect_persistent(th, two_operand_minmax, port_schedule, port_ray_setup),
                           compact=plain.get("compact") or build_compact(),
                           intersect=build_intersect(True) if port_triangle_test else
                           plain.get("intersect") or build_intersect())
    return PROGRAMS[k]


def trace_batch(dev, bvh, rays: np.ndarray, block: int = 64, buffer_per_ray: int = 8, first_limit: int = 2,
                max_passes: int = 10_000, scene_addrs=None, collect: str = "plain",
                two_operand_minmax: bool = False, port_schedule: bool = False,
                port_triangle_test: bool = False, port_ray_setup: bool = False) -> BatchRun:
    """Run batch tracing on Device `dev`; returns hits and the statistics of every launch.
    collect: "plain", "warp" (persistent leaf collection refilled per warp), "25"/"50" (dynamic
    fetch below 25% / 50% active lanes). two_operand_minmax: leaf collection's slab test as nvcc
    compiles it for Volta and later (depth_first.build_kernel); port_schedule: its inner step in the
    CUDA port's order (PORT_LOAD_SCHEDULE; needs two_operand_minmax), port_triangle_test: the
    intersection kernel's triangle test in the port's (build_intersect), port_ray_setup: leaf
    collection's 1/d in the port's form (depth_first.derive_ray_registers). Rays are checked by
    `rays.validate_rays` (the reference's check and message)."""
    rays = validate_rays(rays)
    progs = programs(collect, two_operand_minmax, port_schedule, port_triangle_test, port_ray_setup)
    persistent = COLLECT_VARIANTS[collect] is not None
    n = len(rays)
    if n == 0:
        raise ValueError("no rays to trace")
    if bvh.max_depth + 2 > DF.STACK_WORDS:
        raise ValueError(f"BVH depth {bvh.max_depth} exceeds the {DF.STACK_WORDS}-entry stack")
    addrs = scene_addrs or DF.upload_scene(dev, bvh)
    rays_addr = dev.upload(rays)
    state = np.zeros((n, STATE_WORDS), np.uint32)
    state[:, 0] = 0  # root
    state[:, 1] = 0  # the sentinel sits in stack word 0
    state[:, 2] = rays[:, 7].view(np.uint32)  # hit t starts at tmax
    state[:, 3] = np.uint32(0xFFFFFFFF)  # hit row -1
    state_addr = dev.upload(state)
    stacks = np.zeros((DF.STACK_WORDS, n), np.uint32)
    stacks[0, :] = STACK_SENTINEL
    stacks_addr = dev.upload(stacks)
    capacity = buffer_per_ray * n
    cand = dev.malloc(4 * capacity)
    cand_count = dev.malloc(4 * n)
    lists = [dev.upload(np.arange(n, dtype=np.uint32)), dev.malloc(4 * n)]
    task_ray, task_slot = dev.malloc(4 * n), dev.malloc(4 * n)
    counters = dev.malloc(12)
    run = BatchRun("batch" if collect == "plain" else f"batch_{collect}", np.empty(0, np.float32),
                   np.empty(0, np.int32))
    n_active, limit, cur = n, first_limit, 0
    while n_active > 0:
        if run.passes >= max_passes:
            raise RuntimeError(f"batch tracing did not finish in {max_passes} passes")
        share = capacity // n_active
        lim = max(1, min(limit, share))
        grid = -(-n_active // block)
        common = {"state": state_addr, "active": lists[cur], "n_active": n_active, "cand_count": cand_count}
        args = dict(common, rays=rays_addr, nodes=addrs["nodes"], stacks=stacks_addr, n_rays=n, cand=cand,
                    slice=lim, limit=lim)
        dev.write(counters, np.zeros(3, np.uint32))  # next-active, tasks, leaf-collection slot counter
        if persistent:
            prog = progs["collect"]
            occ = dev.config.occupancy(block, prog.n_regs, prog.shared_bytes)
            cgrid = min(grid, dev.config.n_sm * occ["blocks_per_sm"])
            st = dev.launch(prog, cgrid, block, dict(args, counters=counters))
        else:
            st = dev.launch(progs["collect"], grid, block, args)
        run.launches.append(("collect", st))
        st = dev.launch(progs["compact"], grid, block, dict(common, next_active=lists[1 - cur], task_ray=task_ray,
                                                           task_slot=task_slot, counters=counters))
        run.launches.append(("compact", st))
        n_next, n_tasks = (int(x) for x in dev.download(counters, 2))
        counts = dev.download(cand_count, n_active, np.uint32)
        run.pass_info.append({"active": n_active, "limit": lim, "collected": int(counts.sum()),
                              "full": int((counts >= lim).sum()), "still_active": n_next, "tasks": n_tasks})
        if n_tasks:
            st = dev.launch(progs["intersect"], -(-n_tasks // block), block,
                            {"rays": rays_addr, "tris": addrs["tris"], "state": state_addr, "task_ray": task_ray,
                             "task_slot": task_slot, "n_tasks": n_tasks, "cand": cand, "slice": lim,
                             "cand_count": cand_count})
            run.launches.append(("intersect", st))
        run.passes += 1
        run.limits.append(lim)
        n_active, cur, limit = n_next, 1 - cur, limit * 2
    final = dev.download(state_addr, STATE_WORDS * n, np.uint32).reshape(n, STATE_WORDS)
    row = final[:, 3].view(np.int32)
    run.t = final[:, 2].view(np.float32).copy()
    run.tri = np.where(row >= 0, bvh.tri_index[np.maximum(row, 0)], -1).astype(np.int32)
    return run
