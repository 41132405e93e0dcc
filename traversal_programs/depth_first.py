"""Depth-first traversal programs (Aila & Laine 2009; Aila, Laine & Karras 2012), written with
simt_sim's KernelBuilder: while-while, if-if, speculative while-while (postpone buffer 1..3),
persistent threads, and dynamic fetch (persistent + speculative, refill below a threshold).

Every kernel reads the GPU-layout BVH (bvh.py) and the ray records (rays.py) from device memory
and writes one result record per ray: (hit t as float32 bits, triangle index into Scene.faces or
-1). The arithmetic (slab test with fma, vmin/vmax span trick, Woop test with fma chains) is the
reference traversal's (reference.py) instruction for instruction, so hits match it bit for bit,
and so do per-ray node and leaf counts of the while-while kernel.

Regions: `traversal` (inner-node steps and their loop control), `intersection` (leaf loops and
ray-triangle tests), `fetch` (ray fetch, setup, result store, dynamic-fetch refills).
Nodes and triangles are read through the read-only path (`ld.ro`: textures on Fermi, the
read-only cache on Kepler, L1 on Hopper); rays and results through global memory; the traversal
stack lives in local memory (interleaved by lane, cached in L1).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from simt_sim import isa
from simt_sim.builder import KernelBuilder, Pred, Reg
from simt_sim.program import Program

from .rays import validate_rays
from .reference import EXIT_SCALE, STACK_SENTINEL

STACK_WORDS = 64  # per-thread traversal stack (BVH depth <= 62)
OOEPS_BITS = isa.f32_bits(2.0 ** -80)
TERMINATOR = -(2 ** 31)  # int32 view of the -0.0f leaf terminator word 0x80000000
PARAMS = ("rays", "nodes", "tris", "tri_index", "results", "n_rays", "counter")


@dataclass(frozen=True)
class KernelSpec:
    """A traversal kernel variant."""
    name: str
    loop: str = "while_while"  # or "if_if"
    postpone: int = 0  # speculative postpone-buffer entries (0 = not speculative)
    persistent: bool = False
    fetch_threshold: int = 0  # dynamic fetch: refill when fewer lanes than this are active
    block: int = 64
    description: str = ""


KERNELS = {k.name: k for k in (
    KernelSpec("while_while", description="while-while (Aila & Laine 2009)"),
    KernelSpec("if_if", loop="if_if", description="if-if: one step or one leaf per outer iteration"),
    KernelSpec("speculative_1", postpone=1, description="speculative while-while, postpone buffer 1"),
    KernelSpec("speculative_2", postpone=2, description="speculative while-while, postpone buffer 2"),
    KernelSpec("speculative_3", postpone=3, description="speculative while-while, postpone buffer 3"),
    KernelSpec("persistent", persistent=True, description="persistent while-while (global ray counter)"),
    KernelSpec("dynamic_fetch_warp", postpone=1, persistent=True, fetch_threshold=0,
               description="persistent speculative; a warp refills only when its last lane finishes"),
    KernelSpec("dynamic_fetch_25", postpone=1, persistent=True, fetch_threshold=8,
               description="dynamic fetch: refill when fewer than 25% of lanes are active"),
    KernelSpec("dynamic_fetch_50", postpone=1, persistent=True, fetch_threshold=16,
               description="dynamic fetch: refill below 50% active lanes"),
    KernelSpec("dynamic_fetch_75", postpone=1, persistent=True, fetch_threshold=24,
               description="dynamic fetch: refill below 75% active lanes"),
)}


class _Ray:
    """Registers of one ray's traversal state."""

    def __init__(self, b: KernelBuilder, n_slots: int, boxes: bool = True, triangles: bool = True,
                 stack: bool = True, two_operand_minmax: bool = False, load_schedule: str | None = None):
        """boxes / triangles / stack: allocate the registers the box test / triangle test /
        traversal stack need (the batch-tracing kernels do only one of the first two, the
        breadth-first intersection kernel has no stack). two_operand_minmax: the slab test's
        spans in two-operand min/max (child_span). load_schedule: the inner step in the CUDA
        port's sm_90 order with this schedule (_port_inner_step, PORT_STEP_ORDERS; None: the study's
        step); the depth-first schedules recompute -(o * idir) per step, so there are no registers
        for it."""
        if load_schedule is not None and load_schedule not in PORT_STEP_ORDERS:
            raise ValueError(f"unknown load schedule {load_schedule!r}; choose one of {LOAD_SCHEDULES}")
        recompute = load_schedule is not None and PORT_STEP_ORDERS[load_schedule][1]
        if load_schedule is not None and not two_operand_minmax:
            raise ValueError("the port's step order needs the two-operand slab test")
        if recompute and not triangles:
            raise ValueError(f"load schedule {load_schedule!r} recomputes -(o * idir) from -o: it needs the "
                             "triangle registers")
        self.two_operand_minmax = two_operand_minmax
        self.load_schedule = load_schedule
        self.ot = b.vreg(4)  # ox, oy, oz, tmin: loaded straight from the ray record
        self.dt = b.vreg(4)  # dx, dy, dz, hit_t (starts as tmax)
        self.o = list(self.ot)[:3]
        self.d = list(self.dt)[:3]
        self.tmin = self.ot[3]
        self.hit_t = self.dt[3]
        self.no = [b.reg() for _ in range(3)] if triangles else None  # -o, for the Woop fma chains
        self.idir = [b.reg() for _ in range(3)] if boxes else None
        # -(o * idir), the slab fma addend (the port's step recomputes it from -o and idir)
        self.nood = [b.reg() for _ in range(3)] if boxes and not recompute else None
        self.hit_row = b.reg()
        self.node = b.reg() if stack else None
        self.sp = b.reg() if stack else None  # byte offset of the stack top in the thread's local array
        self.slots = [b.reg() for _ in range(n_slots)]  # postponed leaves (>= 0: empty)
        self.stack_space = "local"
        self.stack_column = None  # global stacks: this ray's column address and the row stride
        self.stack_stride = None
        self.stride_reloaded = False  # inside the port's step: the global stack's stride re-read per use
        self.triangle_test = "study"  # or the port's (TRIANGLE_TESTS, _intersect_leaf)
        self.port_ray_setup = False  # 1/d as the port's SASS computes it (derive_ray_registers)
        self.vote_pt = None  # a true predicate (SASS's PT) where the speculative step's vote runs as the
        # port's SASS does (_postpone; build_kernel's port_warp_vote); None: the study's vote


def _setup_ray(b: KernelBuilder, r: _Ray, ray_index: Reg, stack_base: int, guard=None):
    """Load the ray record, precompute 1/d and -o/d, reset hit and stack (guarded)."""
    with b.scope():
        addr = b.imad(ray_index, 32, b.param("rays"))
        b.ld("global", addr, width=4, out=r.ot, guard=guard)
        b.ld("global", addr, offset=16, width=4, out=r.dt, guard=guard)
    derive_ray_registers(b, r, guard)
    b.mov(-1, out=r.hit_row, guard=guard)
    b.mov(0, out=r.node, guard=guard)  # the root
    b.mov(stack_base, out=r.sp, guard=guard)
    with b.scope():
        b.st("local", r.sp, b.mov(STACK_SENTINEL), guard=guard)
    for s in r.slots:
        b.mov(0, out=s, guard=guard)


def derive_ray_registers(b: KernelBuilder, r: _Ray, guard=None):
    """From the loaded origin and direction: -o (triangle test) and 1/d, -o/d (box test), for
    the registers `r` has (guarded)."""
    with b.scope():
        # the port's reciprocal needs -1.0 in a register (its FFMA has it as an immediate)
        minus_one = b.mov(-1.0) if r.port_ray_setup and r.idir is not None else None
        for k in range(3):
            _derive_component(b, r, k, minus_one, guard)


def _derive_component(b: KernelBuilder, r: _Ray, k: int, minus_one, guard):
    """-o, 1/d and -o/d of component k (derive_ray_registers)."""
    with b.scope():
        dk = r.d[k]
        if r.no is not None:
            b.fneg(r.o[k], out=r.no[k], guard=guard)
        if r.idir is not None:
            # idir = 1 / (|d| > 2^-80 ? d : copysign(2^-80, d))
            big = b.fsetp("gt", b.fabs(dk), 2.0 ** -80)
            tiny = b.or_(b.and_(dk, TERMINATOR), OOEPS_BITS)
            if r.port_ray_setup:  # the port's IEEE reciprocal: a range check and branch per component
                _port_reciprocal(b, b.sel(big, dk, tiny), r.idir[k], minus_one, guard=guard)
            else:
                b.frcp(b.sel(big, dk, tiny), out=r.idir[k], guard=guard)
            if r.nood is not None:
                b.fneg(b.fmul(r.o[k], r.idir[k]), out=r.nood[k], guard=guard)


def _stack_addr(b: KernelBuilder, r: _Ray) -> Reg:
    """Address of the stack top: the byte offset itself in local memory; in a global stack
    array (batch tracing keeps stacks across launches) word j of ray k sits at
    column + j * 4 * n_rays, column = stacks + 4 * k (coalesced like local memory)."""
    if r.stack_column is None:
        return r.sp
    if r.stride_reloaded:  # the port's step re-reads the row stride (n_rays) from the constant bank
        return b.imad(r.sp, b.param("n_rays"), r.stack_column)
    return b.imad(r.sp, r.stack_stride, r.stack_column)


def _push(b: KernelBuilder, r: _Ray, value: Reg, guard=None):
    b.iadd(r.sp, 4, out=r.sp, guard=guard)
    with b.scope():
        b.st(r.stack_space, _stack_addr(b, r), value, guard=guard)


def _pop(b: KernelBuilder, r: _Ray, dst: Reg, guard=None):
    with b.scope():
        b.ld(r.stack_space, _stack_addr(b, r), out=dst, guard=guard)
    b.iadd(r.sp, -4, out=r.sp, guard=guard)


def child_span(b: KernelBuilder, r: _Ray, xy, z_lo, z_hi, cmin, cmax):
    """Entry and (scaled) exit distance of the ray into one child box: xy = (lo.x, hi.x, lo.y,
    hi.y), z_lo / z_hi; the box is hit iff cmax >= cmin (the reference's _child_spans)."""
    ix, iy, iz = r.idir
    nx, ny, nz = r.nood
    with b.scope():
        lox, hix = b.ffma(xy[0], ix, nx), b.ffma(xy[1], ix, nx)
        loy, hiy = b.ffma(xy[2], iy, ny), b.ffma(xy[3], iy, ny)
        loz, hiz = b.ffma(z_lo, iz, nz), b.ffma(z_hi, iz, nz)
        # entry = max(min x, min y, max(min z, tmin)); exit = min(max x, max y, min(max z, hit_t));
        # the int-compare min/max of float bits decides exactly here because tmin, hit_t >= 0
        if r.two_operand_minmax:
            # the same operations without 3-operand min/max (Volta and later have none: nvcc emits
            # 12 two-operand FMNMX per child for Hopper, 6 per bound), hence bit-identical spans
            b.imax(b.imax(b.fmin(lox, hix), b.fmin(loy, hiy)), b.imax(b.imin(loz, hiz), r.tmin), out=cmin)
            b.imin(b.imin(b.fmax(lox, hix), b.fmax(loy, hiy)), b.imin(b.imax(loz, hiz), r.hit_t), out=cmax)
        else:  # Kepler's vmin/vmax (Aila & Laine's span trick): 4 instructions per bound
            b.imax3(b.fmin(lox, hix), b.fmin(loy, hiy), b.vminmax(loz, hiz, r.tmin), out=cmin)
            b.imin3(b.fmax(lox, hix), b.fmax(loy, hiy), b.vmaxmin(loz, hiz, r.hit_t), out=cmax)
        b.fmul(cmax, EXIT_SCALE, out=cmax)  # conservative against rounding (reference.EXIT_SCALE)


def _inner_step(b: KernelBuilder, r: _Ray, nodes: Reg):
    """One inner node: fetch both child boxes, slab test, go to the nearer hit child and push
    the other, or pop when neither is hit (Aila-Laine, vmin/vmax span trick). With a load
    schedule on the ray (build_kernel's port_schedule), the same step in the CUDA port's order."""
    if r.load_schedule is not None:
        _port_inner_step(b, r, r.load_schedule)
        return
    with b.scope():
        addr = b.imad(r.node, 64, nodes)
        n0 = b.ld("ro", addr, width=4)  # c0.lo.x c0.hi.x c0.lo.y c0.hi.y
        n1 = b.ld("ro", addr, offset=16, width=4)  # c1.lo.x c1.hi.x c1.lo.y c1.hi.y
        n2 = b.ld("ro", addr, offset=32, width=4)  # c0.lo.z c0.hi.z c1.lo.z c1.hi.z
        ch = b.ld("ro", addr, offset=48, width=2)  # child0 child1
        spans = [(b.reg(), b.reg()), (b.reg(), b.reg())]
        for (xy, z), (cmin, cmax) in zip(((n0, 0), (n1, 2)), spans):  # one child's slabs live at a time
            child_span(b, r, xy, n2[z], n2[z + 1], cmin, cmax)
        (c0min, c0max), (c1min, c1max) = spans
        tc0 = b.fsetp("ge", c0max, c0min)
        tc1 = b.fsetp("ge", c1max, c1min)
        _descend(b, r, tc0, tc1, c0min, c1min, ch)
        none = b.por(tc0, tc1)
        _pop(b, r, r.node, guard=~none)


def _descend(b: KernelBuilder, r: _Ray, tc0: Pred, tc1: Pred, c0min: Reg, c1min: Reg, ch, guard=None):
    """Go to the nearer hit child (ch = child0, child1) and push the other where both are hit
    (guard: only lanes that hit a child, where ch was loaded for those alone)."""
    swap = b.fsetp("lt", c1min, c0min)
    both = b.pand(tc0, tc1)
    first1 = b.por(b.pand(both, swap), ~tc0)  # go to child1 first
    b.sel(first1, ch[1], ch[0], out=r.node, guard=guard)
    other = b.sel(first1, ch[0], ch[1])
    _push(b, r, other, guard=both)


# How nvcc (13.0, sm_90) schedules the CUDA ports' inner step, as a sequence of its parts: the loads of the
# first child's x / y box ("box0", offset 0x0), the second child's ("box1", 0x10), both children's z slabs
# ("z", 0x20), and the arithmetic: a child's x / y slabs ("xy0", "xy1") and its z slabs with the exit scale
# ("z0", "z1"). The depth-first kernels recompute -(o * idir) per step (one FMUL per axis); batch tracing's
# leaf collection keeps it in registers (nvcc hoists it out of the loop: the collection has no triangle
# test competing for registers). Read from each kernel's SASS: the depth-first kernels' from the ncu
# source pages (test_355), batch tracing's from cuobjdump of the cubin the device ran (test_361).
PORT_STEP_ORDERS = {
    # the three box loads, then the arithmetic
    "together": (("box0", "box1", "z", "xy0", "xy1", "z0", "z1"), True),
    # the first child's x / y box and its slabs, then the second child's box and the z slabs (nvcc reuses
    # the registers: two L1 round trips per step)
    "split_child": (("box0", "xy0", "box1", "z", "xy1", "z0", "z1"), True),
    # batch_collect: the loads together, second child first, and the second child's arithmetic first
    "second_child_together": (("box1", "z", "box0", "xy1", "z1", "xy0", "z0"), False),
    # batch_collect_fetch0: the second child's box and x / y slabs, then the z slabs' and the first child's boxes
    "second_child_xy_first": (("box1", "xy1", "z", "box0", "z1", "xy0", "z0"), False),
    # batch_collect_fetch8 / 16: the second child's and the z boxes, the second child's span, then the first's box
    "second_child_first": (("box1", "z", "xy1", "z1", "box0", "xy0", "z0"), False),
}
LOAD_SCHEDULES = tuple(PORT_STEP_ORDERS)
PORT_LOAD_SCHEDULE = {"while_while": "together", "if_if": "together", "speculative_1": "together",
                      "speculative_2": "together", "speculative_3": "together", "persistent": "split_child",
                      "dynamic_fetch_warp": "together", "dynamic_fetch_25": "together", "dynamic_fetch_50": "together",
                      "dynamic_fetch_75": "together"}


def _port_inner_step(b: KernelBuilder, r: _Ray, schedule: str):
    """The inner step in the order the CUDA port's sm_90 SASS runs it, with _inner_step's arithmetic
    in two-operand min/max (so the same spans, hits and node counts, bit for bit):
    - the node pointer reloaded from the constant bank per step (ldparam: the port's LDC + IMAD.WIDE);
    - where the schedule says so, -(o * idir) recomputed per axis before its slabs (the port's FMUL,
      then FFMA(box, idir, -t)): here fmul(-o, idir), equal to it bit for bit (rounding is sign-symmetric);
    - the box loads and the two children's arithmetic in the order of `schedule` (PORT_STEP_ORDERS);
    - the pop (predicated) before the child indices, which are loaded only by lanes that hit a child;
      a global stack's row stride (batch tracing) re-read from the constant bank at the pop and the push,
      as the port's LDC / ULDC do.
    Not reproduced: the port's BSSY / BSYNC convergence barriers and its address arithmetic
    (IMAD.SHL), about 3 of its 64-67 instructions per step; batch tracing's per-step LDC of the
    per-pass limit (nvcc issues it early in the step, where its latency is hidden)."""
    order, recompute = PORT_STEP_ORDERS[schedule]
    ix, iy, iz = r.idir
    with b.scope(), contextlib.ExitStack() as parts:
        base = b.param("nodes")  # the port's per-step LDC of the node pointer
        addr = b.imad(r.node, 64, base)
        boxes = [b.vreg(4), b.vreg(4)]  # c0.lo.x c0.hi.x c0.lo.y c0.hi.y; c1's
        n2 = b.vreg(4)  # c0.lo.z c0.hi.z c1.lo.z c1.hi.z
        loads = {"box0": (0, boxes[0]), "box1": (16, boxes[1]), "z": (32, n2)}
        spans = [(b.reg(), b.reg()), (b.reg(), b.reg())]  # x / y bounds first, then with z: (entry, exit)
        addend = list(r.nood) if not recompute else [None, None, None]  # -(o * idir) per axis
        open_part = None  # the arithmetic part ("xy" / "z") whose recomputed addends are live
        for part in order:
            if part in loads:
                off, out = loads[part]
                b.ld("ro", addr, offset=off, width=4, out=out)
                continue
            kind, k = part[:-1], int(part[-1])
            if recompute and open_part is not None and kind != open_part:
                parts.close()  # free the recomputed addends after the last part that reads them
                open_part = None
            if recompute and open_part is None:
                parts.enter_context(b.scope())
                axes = (0, 1) if kind == "xy" else (2,)
                for a in axes:
                    addend[a] = b.fmul(r.no[a], r.idir[a])
                open_part = kind
            cmin, cmax = spans[k]
            with b.scope():
                if kind == "xy":
                    n = boxes[k]
                    lox, hix = b.ffma(n[0], ix, addend[0]), b.ffma(n[1], ix, addend[0])
                    loy, hiy = b.ffma(n[2], iy, addend[1]), b.ffma(n[3], iy, addend[1])
                    b.imax(b.fmin(lox, hix), b.fmin(loy, hiy), out=cmin)
                    b.imin(b.fmax(lox, hix), b.fmax(loy, hiy), out=cmax)
                else:
                    loz, hiz = b.ffma(n2[2 * k], iz, addend[2]), b.ffma(n2[2 * k + 1], iz, addend[2])
                    b.imax(cmin, b.imax(b.imin(loz, hiz), r.tmin), out=cmin)
                    b.imin(cmax, b.imin(b.imax(loz, hiz), r.hit_t), out=cmax)
            if kind == "z":
                b.fmul(cmax, EXIT_SCALE, out=cmax)
        parts.close()
        (c0min, c0max), (c1min, c1max) = spans
        tc0 = b.fsetp("ge", c0max, c0min)
        tc1 = b.fsetp("ge", c1max, c1min)
        some = b.por(tc0, tc1)  # a child is hit
        r.stride_reloaded = True
        try:
            _pop(b, r, r.node, guard=~some)
            ch = b.ld("ro", addr, offset=48, width=2, guard=some)  # child0 child1, for lanes that hit a child
            _descend(b, r, tc0, tc1, c0min, c1min, ch, guard=some)
        finally:
            r.stride_reloaded = False


# The CUDA port's reciprocal 1 / dz (nvcc's IEEE division for sm_90): a range check of the exponent, a taken
# branch to the fast path (a call to a slow subroutine otherwise), MUFU.RCP and one Newton step.
RCP_RANGE_BIAS, RCP_EXPONENT_MASK, RCP_RANGE_LIMIT = 0x1800000, 0x7F800000, 0x1FFFFFF
TRIANGLE_TESTS = ("study", "port", "port_reloaded", "port_reloaded_early")  # _Ray.triangle_test
# where the depth-first ports re-read the triangle pointer (LDC.64 of the kernel parameter) inside their
# triangle loop, from cuobjdump -sass of the cubin the device ran: "early" right after the terminator check,
# before the first row's fma chains ("port_reloaded_early"); "after" after the reciprocal ("port_reloaded",
# as batch tracing's intersection kernel); build_kernel's port_tris_reload
PORT_TRIS_RELOAD = {"while_while": "early", "if_if": "after", "speculative_1": "early", "speculative_2": "early",
                    "speculative_3": "early", "persistent": "after", "dynamic_fetch_warp": "after",
                    "dynamic_fetch_25": "after", "dynamic_fetch_50": "after", "dynamic_fetch_75": "after"}


def _port_reciprocal(b: KernelBuilder, x: Reg, out: Reg, minus_one: Reg, guard: Pred | None = None):
    """out = 1 / x, as the port's SASS computes it: VIADD / LOP3 / ISETP check that x's exponent is
    in the range where the fast path is exact, a branch over the slow path (a CALL in the port; taken
    by every lane with an ordinary x), then MUFU.RCP and the Newton step FFMA, FADD.FTZ, FFMA. The
    engine's frcp already returns the correctly rounded reciprocal, which is what the port's Newton
    step yields, so the step's three instructions keep its dependencies and costs and leave the value
    as it is (the last one adds 0 x the residual). minus_one: a register holding -1.0 (the port's
    FFMA has it as an immediate, the engine's ffma only its b operand). guard: only the lanes where it
    holds compute (a pand each for the fast and the slow path; the port branches around the code)."""
    with b.scope():
        in_range = b.usetp("gt", b.and_(b.iadd(x, RCP_RANGE_BIAS), RCP_EXPONENT_MASK), RCP_RANGE_LIMIT)
        slow = ~in_range
        if guard is not None:
            slow = b.pand(slow, guard)
            in_range = b.pand(in_range, guard)
        with b.if_(slow):  # the slow path (tiny, huge, zero or non-finite x)
            b.frcp(x, out=out)
        b.frcp(x, out=out, guard=in_range)
        residual = b.ffma(x, out, minus_one, guard=in_range)  # x * r - 1
        b.ffma(b.fneg(residual, guard=in_range), 0.0, out, out=out, guard=in_range)


def _intersect_leaf(b: KernelBuilder, r: _Ray, leaf: Reg, tris: Reg, tie=None):
    """Test every triangle of the leaf `leaf` (= ~first row) until the -0.0f terminator.

    tie: for kernels that test leaves in another order than the reference (breadth_first.py),
    tie(b, t, row, hit) -> Pred emits code deciding, where the barycentric test passed, whether
    the triangle becomes the hit now (closer than hit_t) and noting one at exactly hit_t for
    the kernel to settle in the reference's order; then t <= hit_t enters the test.

    r.triangle_test "port" (build_kernel's port_triangle_test): the test as the CUDA port's sm_90
    SASS runs it, with the same arithmetic: the reciprocal as _port_reciprocal, and the third row's
    test predicated instead of branched over; "port_reloaded" (batch tracing's intersection kernel)
    also re-reads the triangle pointer from the constant bank per triangle, after the reciprocal,
    as the port's LDC does (its next three loads wait for it); "port_reloaded_early" re-reads it right
    after the terminator check, before the first row's chains (PORT_TRIS_RELOAD: where each depth-first
    port does; build_kernel's port_tris_reload). Not reproduced: the port's 64-bit
    address increment (IADD3 + IADD3.X, one instruction more per triangle)."""
    port = r.triangle_test != "study"
    if port and tie is not None:
        raise ValueError("the port's triangle test has no tie hook (breadth-first programs use the study's)")
    with b.scope():
        row = b.not_(leaf)
        taddr = b.imad(row, 16, tris)
        ox, oy, oz = r.o
        nox, noy, noz = r.no
        dx, dy, dz = r.d
        minus_one = b.mov(-1.0) if port else None
        with b.loop():
            t = b.reg()
            with b.scope():
                w0 = b.ld("ro", taddr, width=4)
                b.break_(guard=b.isetp("eq", w0[0], TERMINATOR))
                if r.triangle_test == "port_reloaded_early":
                    b.imad(row, 16, b.param("tris"), out=taddr)
                oz_ = b.ffma(noz, w0[2], b.ffma(noy, w0[1], b.ffma(nox, w0[0], w0[3])))
                dz_ = b.ffma(dz, w0[2], b.ffma(dy, w0[1], b.fmul(dx, w0[0])))
                if port:
                    rcp = b.reg()
                    _port_reciprocal(b, dz_, rcp, minus_one)
                    if r.triangle_test == "port_reloaded":
                        b.imad(row, 16, b.param("tris"), out=taddr)
                    b.fmul(oz_, rcp, out=t)
                else:
                    b.fmul(oz_, b.frcp(dz_), out=t)
            with b.scope():
                in_range = b.pand(b.fsetp("gt", t, r.tmin), b.fsetp("lt" if tie is None else "le", t, r.hit_t))
            with b.if_(in_range):
                u = b.reg()
                with b.scope():
                    w1 = b.ld("ro", taddr, offset=16, width=4)
                    ox_ = b.ffma(oz, w1[2], b.ffma(oy, w1[1], b.ffma(ox, w1[0], w1[3])))
                    dx_ = b.ffma(dz, w1[2], b.ffma(dy, w1[1], b.fmul(dx, w1[0])))
                    b.ffma(t, dx_, ox_, out=u)
                with b.scope():
                    u_ok = b.fsetp("ge", u, 0.0)
                    if port:  # the port predicates the third row's test on u >= 0
                        w2 = b.ld("ro", taddr, offset=32, width=4, guard=u_ok)
                        oy_ = b.ffma(oz, w2[2], b.ffma(oy, w2[1], b.ffma(ox, w2[0], w2[3], guard=u_ok),
                                                       guard=u_ok), guard=u_ok)
                        dy_ = b.ffma(dz, w2[2], b.ffma(dy, w2[1], b.fmul(dx, w2[0], guard=u_ok), guard=u_ok),
                                     guard=u_ok)
                        v = b.ffma(t, dy_, oy_, guard=u_ok)
                        v_ok = b.fsetp("ge", v, 0.0, guard=u_ok)
                        uv_ok = b.fsetp("le", b.fadd(u, v, guard=u_ok), 1.0, guard=u_ok)
                        hit = b.pand(u_ok, b.pand(v_ok, uv_ok))  # lanes with u < 0 keep stale v / uv predicates
                        b.mov(t, out=r.hit_t, guard=hit)
                        b.mov(row, out=r.hit_row, guard=hit)
                if not port:
                    with b.if_(u_ok), b.scope():
                        hit = b.pred() if tie is not None else None
                        with b.scope() if tie is not None else contextlib.nullcontext():  # free w2 for the tie code
                            w2 = b.ld("ro", taddr, offset=32, width=4)
                            oy_ = b.ffma(oz, w2[2], b.ffma(oy, w2[1], b.ffma(ox, w2[0], w2[3])))
                            dy_ = b.ffma(dz, w2[2], b.ffma(dy, w2[1], b.fmul(dx, w2[0])))
                            v = b.ffma(t, dy_, oy_)
                            hit = b.pand(b.fsetp("ge", v, 0.0), b.fsetp("le", b.fadd(u, v), 1.0), out=hit)
                        if tie is not None:
                            hit = tie(b, t, row, hit)
                        b.mov(t, out=r.hit_t, guard=hit)
                        b.mov(row, out=r.hit_row, guard=hit)
            b.iadd(taddr, 48, out=taddr)  # port_reloaded: from the pointer re-read above, as the port's next loads
            b.iadd(row, 3, out=row)


def _store_result(b: KernelBuilder, r: _Ray, ray_index: Reg, guard=None):
    with b.scope():
        results, tri_index = b.param("results"), b.param("tri_index")
        out = b.vreg(2)
        b.mov(r.hit_t, out=out[0], guard=guard)
        b.mov(-1, out=out[1], guard=guard)
        has_hit = b.isetp("ge", r.hit_row, 0)
        hit_and = b.pand(has_hit, guard) if guard is not None else has_hit
        b.ld("global", b.imad(r.hit_row, 4, tri_index), out=out[1], guard=hit_and)
        b.st("global", b.imad(ray_index, 8, results), out, guard=guard)


def _park_leaf(b: KernelBuilder, r: _Ray, cond: Pred):
    """Where cond holds (node is a leaf and a slot is free): move node into the first free
    slot and pop the next node. Slots always hold a prefix of leaves, then empties (>= 0)."""
    with b.scope():
        empty = [b.isetp("ge", s, 0) for s in r.slots]
        for k, s in enumerate(r.slots):
            # slot k is the first free one iff it is empty and slot k-1 is not
            p = b.pand(cond, empty[k]) if k == 0 else b.pand(b.pand(cond, empty[k]), ~empty[k - 1])
            b.mov(r.node, out=s, guard=p)
        _pop(b, r, r.node, guard=cond)


def _postpone(b: KernelBuilder, r: _Ray):
    """Speculative traversal: a lane whose node is a leaf parks it in its first free slot and
    pops the next node; the warp leaves traversal once every active lane holds a leaf."""
    with b.scope():
        has_room = b.isetp("ge", r.slots[-1], 0)
        _park_leaf(b, r, b.pand(b.isetp("lt", r.node, 0), has_room))
        want = b.isetp("ge", r.slots[0], 0)
        if r.vote_pt is not None:
            # the port's __any_sync(__activemask(), ...): VOTE.ANY R, PT, PT (the active mask), WARPSYNC R
            # (a read of it), then the vote
            active = b.ballot(r.vote_pt)
            b.warpsync(active)
        need_leaf = b.vote_any(want)
        b.break_(guard=~need_leaf)


def _leaf_rounds(b: KernelBuilder, r: _Ray, tris: Reg, speculative: bool):
    if not speculative:
        with b.while_(lambda: b.isetp("lt", r.node, 0)):
            with b.scope():
                leaf = b.mov(r.node)
                _pop(b, r, r.node)
                _intersect_leaf(b, r, leaf, tris)
        return
    with b.while_(lambda: b.isetp("lt", r.slots[0], 0)):
        _intersect_leaf(b, r, r.slots[0], tris)
        for k in range(len(r.slots) - 1):  # dequeue the tested leaf
            b.mov(r.slots[k + 1], out=r.slots[k])
        b.mov(0, out=r.slots[-1])
        with b.scope():
            _park_leaf(b, r, b.isetp("lt", r.node, 0))  # a leaf in node joins the queue


def _traverse(b: KernelBuilder, r: _Ray, nodes: Reg, tris: Reg, spec: KernelSpec):
    """The traversal loop of one ray (no fetching)."""
    speculative = spec.postpone > 0
    if spec.loop == "if_if":
        with b.while_(lambda: b.isetp("ne", r.node, STACK_SENTINEL)):
            with b.region("traversal"):
                with b.if_(b.usetp("lt", r.node, STACK_SENTINEL)):
                    _inner_step(b, r, nodes)
            with b.region("intersection"):
                with b.if_(b.isetp("lt", r.node, 0)):
                    with b.scope():
                        leaf = b.mov(r.node)
                        _pop(b, r, r.node)
                        _intersect_leaf(b, r, leaf, tris)
        return
    with b.while_(lambda: b.isetp("ne", r.node, STACK_SENTINEL)):
        with b.region("traversal"):
            with b.while_(lambda: b.usetp("lt", r.node, STACK_SENTINEL)):  # 0 <= node < sentinel
                _inner_step(b, r, nodes)
                if speculative:
                    _postpone(b, r)
        with b.region("intersection"):
            _leaf_rounds(b, r, tris, speculative)
        if spec.fetch_threshold > 0:
            with b.region("fetch"), b.scope():
                active = b.popc(b.ballot(b.pset(True)))
                b.break_(guard=b.isetp("lt", active, spec.fetch_threshold))


def build_kernel(spec: KernelSpec | str, two_operand_minmax: bool = False, port_schedule: bool = False,
                 port_triangle_test: bool = False, port_ray_setup: bool = False,
                 port_tris_reload: bool = False, port_warp_vote: bool = False) -> Program:
    """The kernel's program. two_operand_minmax: the slab test without 3-operand min/max, as
    nvcc compiles it for Volta and later; port_schedule (needs two_operand_minmax): the inner step
    in the order nvcc schedules the CUDA port for sm_90 (_port_inner_step, with the kernel's
    PORT_LOAD_SCHEDULE). Both are how the H100 correlation builds the programs; the default is the
    study's Fermi / Kepler form. port_triangle_test (needs two_operand_minmax): the ray-triangle
    test as the port's SASS runs it (_intersect_leaf, _port_reciprocal), the same arithmetic.
    port_ray_setup (needs two_operand_minmax): the ray's 1/d as the port's SASS computes it, three
    _port_reciprocal one after another (derive_ray_registers), the same values. port_tris_reload (needs
    port_triangle_test): the triangle pointer re-read from the constant bank per triangle where the
    kernel's port does (PORT_TRIS_RELOAD). port_warp_vote: the speculative step's vote as the port's
    __any_sync(__activemask(), ...) runs (_postpone: the active mask voted and warp-synced first)."""
    if isinstance(spec, str):
        if spec not in KERNELS:
            raise ValueError(f"unknown kernel {spec!r}; choose one of {sorted(KERNELS)}")
        spec = KERNELS[spec]
    if (port_schedule or port_triangle_test or port_ray_setup) and not two_operand_minmax:
        raise ValueError("port_schedule / port_triangle_test / port_ray_setup are the sm_90 port's order: they "
                         "need two_operand_minmax=True")
    if port_tris_reload and not port_triangle_test:
        raise ValueError("port_tris_reload is part of the port's triangle test: it needs port_triangle_test=True")
    schedule = PORT_LOAD_SCHEDULE.get(spec.name, "together") if port_schedule else None
    b = KernelBuilder(spec.name)
    with b.region("fetch"):
        b.declare_params(*PARAMS)
        nodes, tris = b.param("nodes"), b.param("tris")  # the only ones the loops need in registers
    stack_base = b.local(STACK_WORDS)
    r = _Ray(b, spec.postpone, two_operand_minmax=two_operand_minmax, load_schedule=schedule)
    r.triangle_test = "port" if port_triangle_test else "study"
    if port_tris_reload:
        r.triangle_test = {"early": "port_reloaded_early", "after": "port_reloaded"}[PORT_TRIS_RELOAD[spec.name]]
    r.port_ray_setup = port_ray_setup
    if port_warp_vote and spec.postpone > 0:
        with b.region("fetch"):
            r.vote_pt = b.pset(True)  # once: SASS's PT costs no instruction
    if not spec.persistent:
        with b.region("fetch"):
            ray_index = b.global_thread_id()
            with b.scope():
                b.exit(guard=b.isetp("ge", ray_index, b.param("n_rays")))
            _setup_ray(b, r, ray_index, stack_base)
        _traverse(b, r, nodes, tris, spec)
        with b.region("fetch"):
            _store_result(b, r, ray_index)
        return b.build()
    # persistent threads: warps take rays from a global counter; with a fetch threshold,
    # lanes whose ray terminated refill while the others keep their stacks (dynamic fetch)
    with b.region("fetch"):
        ray_index = b.mov(-1)
        b.mov(STACK_SENTINEL, out=r.node)
    with b.loop():
        with b.region("fetch"), b.scope():
            done = b.isetp("eq", r.node, STACK_SENTINEL)
            _store_result(b, r, ray_index, guard=b.pand(done, b.isetp("ge", ray_index, 0)))
            mask = b.ballot(done)
            count = b.popc(mask)
            rank = b.popc(b.and_(mask, b.s2r("lanemask_lt")))
            leader = b.popc(b.isub(b.and_(mask, b.isub(0, mask)), 1))  # lowest terminated lane
            base = b.reg()
            b.atom("global", "add", b.param("counter"), count, out=base, guard=b.pand(done, b.isetp("eq", rank, 0)))
            base = b.shfl_idx(base, leader)
            b.iadd(base, rank, out=ray_index, guard=done)
            b.exit(guard=b.pand(done, b.isetp("ge", ray_index, b.param("n_rays"))))
            _setup_ray(b, r, ray_index, stack_base, guard=done)
        _traverse(b, r, nodes, tris, spec)
    return b.build()


# ---- running a kernel ------------------------------------------------------------------------------
@dataclass
class TraceRun:
    kernel: str
    t: np.ndarray  # float32 per ray (tmax on a miss)
    tri: np.ndarray  # int32 per ray, index into Scene.faces, -1 on a miss
    stats: object  # simt_sim.stats.KernelStats
    grid: int
    block: int


def upload_scene(dev, bvh):
    return {"nodes": dev.upload(bvh.nodes), "tris": dev.upload(bvh.tri_woop),
            "tri_index": dev.upload(bvh.tri_index)}


def trace(dev, spec: KernelSpec | str, bvh, rays: np.ndarray, scene_addrs=None, keep_per_warp=False,
          program: Program | None = None) -> TraceRun:
    """Run one traversal kernel over `rays` on Device `dev`; returns hits and statistics.
    Rays are checked by `rays.validate_rays` (the reference's check and message)."""
    rays = validate_rays(rays)
    spec = KERNELS[spec] if isinstance(spec, str) else spec
    prog = program or build_kernel(spec)
    if bvh.max_depth + 2 > STACK_WORDS:
        raise ValueError(f"BVH depth {bvh.max_depth} exceeds the kernels' {STACK_WORDS}-entry stack")
    n = len(rays)
    if n == 0:
        raise ValueError("no rays to trace")
    addrs = scene_addrs or upload_scene(dev, bvh)
    rays_addr = dev.upload(rays)
    results = dev.malloc(8 * n)
    counter = dev.upload(np.zeros(1, np.uint32))
    block = spec.block
    if spec.persistent:
        occ = dev.config.occupancy(block, prog.n_regs, prog.shared_bytes)
        grid = min(dev.config.n_sm * occ["blocks_per_sm"], -(-n // block))
    else:
        grid = -(-n // block)
    args = dict(addrs, rays=rays_addr, results=results, n_rays=n, counter=counter)
    stats = dev.launch(prog, grid, block, args, keep_per_warp=keep_per_warp)
    out = dev.download(results, 2 * n, np.uint32).reshape(n, 2)
    return TraceRun(spec.name, out[:, 0].view(np.float32).copy(), out[:, 1].view(np.int32).copy(), stats, grid, block)


def instruction_counts(two_operand_minmax: bool = False, load_schedule: str | None = None) -> dict:
    """Static instruction counts of the inner-node step and the ray-triangle test, for the
    comparison with the published SASS-level counts (about 40-50 and 30-35). Every depth-first
    kernel emits the same step and test (built here once more, as the kernels build them);
    load_schedule: the port's step (_port_inner_step) with that schedule."""
    from simt_sim.builder import KernelBuilder as _KB

    b = _KB("count")
    r = _Ray(b, 0, two_operand_minmax=two_operand_minmax, load_schedule=load_schedule)
    start = b.pc
    _inner_step(b, r, b.reg())
    inner = b.pc - start
    start = b.pc
    _intersect_leaf(b, r, b.reg(), b.reg())
    leaf = b.pc - start
    return {"inner_node_step": inner, "leaf_with_one_triangle_test": leaf}
