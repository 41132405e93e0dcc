"""Traversal programs: every kernel's hits equal the reference on every generation (default scene,
and the shared scenes sibenik, conference and museum where present); the mechanisms the study measures show up in the engine's
counters; the CLI runs and saves checkable hits."""
import json

import numpy as np
import pytest

from simt_sim.config import GTX590, GTX680
from simt_sim.device import Device
from traversal_programs import depth_first as DF
from traversal_programs.scenes import SHARED_SCENE_FILES, shared_scene_path
from traversal_programs.study import ValidationError, check_hits, prepare, run_kernel

SMALL = GTX680.with_(n_sm=2)  # fewer SMs: persistent kernels take several rounds of rays


def _work(scene):
    if scene in SHARED_SCENE_FILES and shared_scene_path(scene) is None:
        pytest.skip(f"shared scene {scene!r} not found (../shared/scenes or $SIMT_SIM_SCENES)")
    return prepare(scene, 32, 24, 1, 3)


@pytest.mark.parametrize("scene", ["default", "sibenik", "conference", "museum"])
@pytest.mark.parametrize("kernel", list(DF.KERNELS) + ["batch", "batch_warp", "batch_25", "batch_50"])
def test_601_hits_match_reference_every_generation(scene, kernel):
    work = _work(scene)
    for g in (1, 2, 3):
        res = run_kernel(work, kernel, SMALL, g)  # raises ValidationError on any differing ray
        assert res["validated"] and res["rays"] == work.n_rays(g) > 0


def test_602_validation_catches_a_wrong_hit():
    work = _work("default")
    gen = work.rays(0, 1)
    run = DF.trace(Device(SMALL), "while_while", work.bvh, gen.rays)
    check_hits(run, gen, "ok")
    i = int(np.flatnonzero(run.tri >= 0)[0])
    run.tri[i] += 1
    with pytest.raises(ValidationError, match="1 rays hit a different triangle"):
        check_hits(run, gen, "tampered")


def _pcs(prog, opname, region) -> list:
    return [pc for pc, ins in enumerate(prog.instructions()) if ins.op == opname and prog.regions[ins.region] == region]


def _trace_checked(kernel, prog, work, gen, batch_phase, label, **batch_options):
    """One traced run of `prog` (a depth-first kernel's) or of batch tracing with the port's step
    order and `batch_options`, its hits checked against the reference: (run, the stats of the launches
    that ran `prog`: the depth-first launch, or batch tracing's `batch_phase` launches)."""
    from traversal_programs import batch as BT

    if kernel == "batch":
        run = BT.trace_batch(Device(SMALL), work.bvh, gen.rays, two_operand_minmax=True, port_schedule=True,
                             **batch_options)
        stats = run.phase_stats(batch_phase)
    else:
        run = DF.trace(Device(SMALL), kernel, work.bvh, gen.rays, program=prog)
        stats = [run.stats]
    check_hits(run, gen, f"{kernel} {label}")
    return run, stats


def _same_hits_counting(kernel, progs, gen_index, label, counted):
    """Trace each of `progs` (variants of one depth-first kernel) on the default scene's generation
    gen_index, each checked against the reference and all with bit-identical hits; returns per program
    the per-pc counters named in `counted`: (opname, region, imm or None, counter) -> the counter at that
    opcode's first pc in the region."""
    work = _work("default")
    gen = work.rays(0, gen_index)
    runs = []
    for prog in progs:
        run, _ = _trace_checked(kernel, prog, work, gen, None, label)
        runs.append((run.tri, run.t.view(np.uint32),
                     [int(run.stats.per_pc[c][_first_pc(prog, op, region, imm=imm)]) for op, region, imm, c in counted]))
    assert all(np.array_equal(runs[0][0], r[0]) and np.array_equal(runs[0][1], r[1]) for r in runs[1:])
    return [r[2] for r in runs]


def _first_pc(prog, opname, region, imm=None):
    for pc, ins in enumerate(prog.instructions()):
        if ins.op == opname and prog.regions[ins.region] == region and (imm is None or ins.imm == imm):
            return pc
    raise AssertionError(f"no {opname} in {region}")


def test_603_while_while_work_equals_reference_statistics():
    # while-while visits exactly the reference's nodes, so the engine's per-instruction thread
    # counts equal the reference's per-ray statistics summed over rays:
    #   first node fetch of the inner step        = inner nodes visited
    #   `not` that turns a leaf into its first row = leaves visited
    #   first triangle-row fetch of the leaf loop  = triangles tested + one terminator per leaf
    work = _work("default")
    for g in (1, 2, 3):
        gen = work.rays(0, g)
        prog = DF.build_kernel("while_while")
        run = DF.trace(Device(SMALL), "while_while", work.bvh, gen.rays, program=prog)
        per_pc = run.stats.per_pc["thread_insts"]
        ref = gen.reference
        assert per_pc[_first_pc(prog, "ld.ro.v4", "traversal", imm=0)] == ref.inner_visited.sum()
        assert per_pc[_first_pc(prog, "not", "intersection")] == ref.leaves_visited.sum()
        assert per_pc[_first_pc(prog, "ld.ro.v4", "intersection", imm=0)] == ref.tris_tested.sum() + \
            ref.leaves_visited.sum()


@pytest.fixture(scope="module")
def mechanism_runs():
    """One view of 64x64 pixels on a 1-SM GTX680 (so persistent warps refill several times)."""
    work = prepare("default", 64, 64, 1, 1)
    cfg = GTX680.with_(n_sm=1)
    out = {}
    for k in ("while_while", "if_if", "speculative_1", "dynamic_fetch_50"):
        for g in (1, 2, 3):
            res = run_kernel(work, k, cfg, g)
            res.pop("_runs")
            out[k, g] = res
    return out


def test_604_simt_efficiency_falls_with_generation(mechanism_runs):
    for k in ("while_while", "dynamic_fetch_50"):
        t = [mechanism_runs[k, g]["simt_efficiency"]["traversal"] for g in (1, 2, 3)]
        kk = [mechanism_runs[k, g]["simt_efficiency"]["kernel"] for g in (1, 2, 3)]
        assert t[0] > t[1] > t[2] and kk[0] > kk[1] > kk[2]


def test_605_dynamic_fetch_raises_traversal_efficiency_for_secondary_rays(mechanism_runs):
    for g in (2, 3):
        ww = mechanism_runs["while_while", g]["simt_efficiency"]["traversal"]
        df = mechanism_runs["dynamic_fetch_50", g]["simt_efficiency"]["traversal"]
        assert df > ww + 0.05


def test_606_if_if_issues_more_instructions_than_while_while(mechanism_runs):
    # measured on primary rays; for the most incoherent generation on this small scene if-if's
    # lockstep stepping can issue fewer (see docs/programs.md)
    assert mechanism_runs["if_if", 1]["warp_insts"] > mechanism_runs["while_while", 1]["warp_insts"]


def test_607_speculative_raises_traversal_efficiency(mechanism_runs):
    for g in (1, 2, 3):
        assert (mechanism_runs["speculative_1", g]["simt_efficiency"]["traversal"]
                > mechanism_runs["while_while", g]["simt_efficiency"]["traversal"])


def test_608_functional_mode_gives_the_same_hits_and_instructions():
    work = _work("default")
    gen = work.rays(0, 2)
    timing = DF.trace(Device(GTX590), "speculative_2", work.bvh, gen.rays)
    functional = DF.trace(Device(GTX590, timing=False), "speculative_2", work.bvh, gen.rays)
    assert np.array_equal(timing.tri, functional.tri) and np.array_equal(timing.t.view(np.uint32),
                                                                          functional.t.view(np.uint32))
    assert timing.stats.architectural() == functional.stats.architectural()


def test_609_instruction_counts_are_lean():
    counts = DF.instruction_counts()
    # published SASS-level counts: inner-node step about 40-50, ray-triangle test about 30-35;
    # ours: 47 per step, 46 for a leaf with one full test (including the leaf loop's terminator
    # check and the loop overhead)
    assert 40 <= counts["inner_node_step"] <= 52
    assert 30 <= counts["leaf_with_one_triangle_test"] <= 50
    for name in DF.KERNELS:
        assert DF.build_kernel(name).n_regs <= GTX590.max_registers_per_thread


def test_610_cli_run_json_and_saved_hits(tmp_path, capsys):
    from experiments.cli import main

    hits = tmp_path / "hits.npz"
    assert main(["run", "--rays", "512", "--kernel", "speculative_1", "--gpu", "GTX590", "--generation", "2",
                 "--json", "--save-hits", str(hits)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["validated"] and res["kernel"] == "speculative_1" and 0 < res["simt_efficiency"]["kernel"] <= 1
    saved = np.load(hits)
    work = prepare("default", 32, 16, 1, 1)  # image_size(512) -> 32 x 16
    gen = work.rays(0, 2)
    ref_face = np.where(gen.reference.tri >= 0, work.scene.source_face[np.maximum(gen.reference.tri, 0)], -1)
    assert np.array_equal(saved["face"], ref_face)
    assert np.array_equal(saved["origins"], gen.rays[:, 0:3])


def test_611_cli_errors_are_clear(tmp_path, capsys):
    from experiments.cli import main

    assert main(["run", "--kernel", "nope", "--rays", "64", "--quiet"]) == 2
    assert "unknown kernel 'nope'" in capsys.readouterr().err
    missing = tmp_path / "missing.obj"
    assert main(["run", "--scene", str(missing), "--rays", "64", "--quiet"]) == 2
    assert "missing.obj" in capsys.readouterr().err
    assert main(["run", "--gpu", "GTX9090", "--rays", "64", "--quiet"]) == 2
    assert "unknown GPU preset" in capsys.readouterr().err


def test_612_batch_tracing_passes_and_phases():
    from traversal_programs import batch as BT

    work = _work("default")
    gen = work.rays(0, 3)
    run = BT.trace_batch(Device(SMALL), work.bvh, gen.rays, first_limit=1, buffer_per_ray=2)
    check_hits(run, gen, "batch")
    # the per-pass candidate limit starts at 1 and doubles, capped by the equal share of the buffer
    assert run.limits[0] == 1 and run.limits[1] == 2 and run.passes >= 3
    phases = [p for p, _ in run.launches]
    assert phases[:2] == ["collect", "compact"] and set(phases) == {"collect", "compact", "intersect"}
    # every collected candidate is tested exactly once: intersection leaf rounds = leaves appended
    # by collection (the candidate stores: one before the step loop for a leaf left from the last
    # pass, one after each step) = the per-pass counts the host read back
    stores = _pcs(BT.programs()["collect"], "st.global", "collect")
    assert len(stores) == 2
    collected = sum(int(s.per_pc["thread_insts"][stores].sum()) for s in run.phase_stats("collect"))
    tested = sum(s.per_pc["thread_insts"][_first_pc(BT.programs()["intersect"], "not", "intersection")]
                 for s in run.phase_stats("intersect"))
    assert collected == tested == sum(p["collected"] for p in run.pass_info) > 0
    assert [p["limit"] for p in run.pass_info] == run.limits and run.pass_info[0]["active"] == gen.n_rays
    assert all(a["still_active"] == b["active"] for a, b in zip(run.pass_info, run.pass_info[1:]))
    assert run.pass_info[-1]["still_active"] == 0


def test_613_leaf_collection_lanes_never_wait_at_a_leaf():
    """Leaf collection appends a leaf in the step that reaches it, so a warp runs exactly as many
    traversal steps as its longest lane (a while-while collection loop made lanes at a leaf wait
    for the whole warp, and ran more). Each lane's own step count is measured by running its
    ray alone in a warp of 32 copies (no divergence: warp steps = that ray's steps)."""
    from traversal_programs import batch as BT

    work = _work("default")
    rays = work.rays(0, 2).rays[:32]
    prog = BT.programs("plain")["collect"]
    fetch = _first_pc(prog, "ld.ro.v4", "traversal")  # the first load of an inner-node step

    def first_pass_steps(r):
        st = BT.trace_batch(Device(SMALL, timing=False), work.bvh, r, first_limit=3).phase_stats("collect")[0]
        return int(st.per_pc["warp_insts"][fetch]), int(st.per_pc["thread_insts"][fetch])

    alone = [first_pass_steps(np.repeat(rays[i:i + 1], 32, axis=0)) for i in range(32)]
    assert all(t == 32 * w for w, t in alone)  # 32 identical lanes: no divergence
    warp, threads = first_pass_steps(rays)
    assert threads == sum(w for w, _ in alone)  # the same steps in total
    assert warp == max(w for w, _ in alone)  # and the warp runs only its longest lane's steps


@pytest.mark.parametrize("kernel", ["while_while", "speculative_2", "dynamic_fetch_50", "batch", "batch_25"])
def test_614_two_operand_minmax_form_is_the_same_traversal(kernel):
    """The slab test without 3-operand min/max (the form nvcc emits for Hopper, used by the H100
    correlation) decomposes imax3 / imin3 / vminmax / vmaxmin exactly: the same hits bit for bit,
    the same per-lane work, and per child box 2 bounds x (6 - 4) = 4 more instructions, so an
    inner-node step has 8 more (49 -> 57) and every warp executes 8 x its inner steps more."""
    from traversal_programs import batch as BT

    assert DF.instruction_counts()["inner_node_step"] + 8 == \
        DF.instruction_counts(two_operand_minmax=True)["inner_node_step"] == 57
    work = _work("default")
    for g in (1, 3):
        gen = work.rays(0, g)
        runs = []
        for two in (False, True):
            dev = Device(SMALL)
            if kernel.startswith("batch"):
                variant = {"batch": "plain", "batch_25": "25"}[kernel]
                prog = BT.programs(variant, two)["collect"]
                run = BT.trace_batch(dev, work.bvh, gen.rays, collect=variant, two_operand_minmax=two)
                stats = run.phase_stats("collect")
            else:
                prog = DF.build_kernel(kernel, two_operand_minmax=two)
                run = DF.trace(dev, kernel, work.bvh, gen.rays, program=prog)
                stats = [run.stats]
            check_hits(run, gen, f"{kernel} two_operand_minmax={two}")
            step = _first_pc(prog, "ld.ro.v4", "traversal", imm=0)
            runs.append(dict(tri=run.tri, t=run.t.view(np.uint32),
                             steps=sum(int(s.per_pc["warp_insts"][step]) for s in stats),
                             step_lanes=sum(int(s.per_pc["thread_insts"][step]) for s in stats),
                             warp_insts=sum(int(s.per_pc["warp_insts"].sum()) for s in stats)))
        three, two = runs
        assert np.array_equal(three["tri"], two["tri"]) and np.array_equal(three["t"], two["t"])
        if kernel in ("while_while", "speculative_2", "batch"):
            # rays sit in fixed warps (no atomic ray counter whose order follows the timing), so
            # every warp takes the same steps with the same lanes
            assert three["step_lanes"] == two["step_lanes"] > 0
            assert three["steps"] == two["steps"]
            assert two["warp_insts"] - three["warp_insts"] == 8 * two["steps"]


@pytest.mark.parametrize("kernel", ["while_while", "speculative_2", "persistent", "dynamic_fetch_50"])
def test_615_port_schedule_is_the_same_traversal(kernel):
    """build_kernel(port_schedule=True): the inner step in the CUDA port's sm_90 order (the node
    pointer reloaded per step, -(o * idir) recomputed per axis, the kernel's box-load order, the
    child indices loaded after the test). The same arithmetic, so the same hits bit for bit and the
    same per-lane steps; per step 1 ldparam + 3 fmul = 4 more instructions than the two-operand step
    (57 -> 61), per warp's ray setup 6 fewer, and 8 fewer registers for the two-operand while-while (58 -> 50: no -(o * idir)
    registers, the slabs' temporaries scoped)."""
    assert DF.instruction_counts(two_operand_minmax=True)["inner_node_step"] + 4 == \
        DF.instruction_counts(two_operand_minmax=True, load_schedule="together")["inner_node_step"] == \
        DF.instruction_counts(two_operand_minmax=True, load_schedule="split_child")["inner_node_step"] == 61
    assert DF.build_kernel("while_while", True).n_regs - 8 == DF.build_kernel("while_while", True, True).n_regs == 50
    work = _work("default")
    for g in (1, 3):
        gen = work.rays(0, g)
        runs = []
        for port in (False, True):
            prog = DF.build_kernel(kernel, two_operand_minmax=True, port_schedule=port)
            run = DF.trace(Device(SMALL), kernel, work.bvh, gen.rays, program=prog)
            check_hits(run, gen, f"{kernel} port_schedule={port}")
            step = _first_pc(prog, "ld.ro.v4", "traversal", imm=0)
            runs.append(dict(tri=run.tri, t=run.t.view(np.uint32), steps=int(run.stats.per_pc["warp_insts"][step]),
                             step_lanes=int(run.stats.per_pc["thread_insts"][step]),
                             warp_insts=int(run.stats.per_pc["warp_insts"].sum())))
        study, port = runs
        assert np.array_equal(study["tri"], port["tri"]) and np.array_equal(study["t"], port["t"])
        if kernel in ("while_while", "speculative_2"):  # rays in fixed warps: the same steps, lane for lane
            assert study["step_lanes"] == port["step_lanes"] > 0 and study["steps"] == port["steps"]
            # and each warp's setup has 2 x 3 instructions fewer (no fneg(fmul(o, idir)) per axis)
            warps = 2 * -(-len(gen.rays) // 64)
            assert port["warp_insts"] - study["warp_insts"] == 4 * port["steps"] - 6 * warps


def test_616_port_schedule_errors_and_load_order():
    """port_schedule needs the two-operand form; an unknown load schedule is an error; the persistent
    kernel's step loads the first child's box, then after 6 slab instructions of it (4 ffma + 2 fmul
    before them) the second box and the z slabs; the others load all three boxes first."""
    with pytest.raises(ValueError, match="two_operand_minmax"):
        DF.build_kernel("while_while", port_schedule=True)
    from simt_sim.builder import KernelBuilder
    with pytest.raises(ValueError, match="unknown load schedule"):
        DF._Ray(KernelBuilder("x"), 0, two_operand_minmax=True, load_schedule="later")
    assert set(DF.PORT_LOAD_SCHEDULE) == set(DF.KERNELS)

    def box_loads(kernel):
        """(offset, slab instructions before it) of the step's three box loads"""
        prog = DF.build_kernel(kernel, two_operand_minmax=True, port_schedule=True)
        ins = list(prog.instructions())
        first = _first_pc(prog, "ld.ro.v4", "traversal", imm=0)
        out, arith = [], 0
        for i in ins[first:first + 40]:
            if i.op == "ld.ro.v4" and i.imm in (0, 16, 32):
                out.append((i.imm, arith))
            arith += i.op in ("ffma", "fmul")
        return out
    assert box_loads("while_while") == [(0, 0), (16, 0), (32, 0)]
    assert box_loads("persistent") == [(0, 0), (16, 6), (32, 6)]  # 2 fmul + 4 ffma of the first child's x / y


@pytest.mark.parametrize("variant", ["plain", "warp", "25"])
def test_617_batch_port_schedule_is_the_same_traversal(variant):
    """batch.programs(port_schedule=True): leaf collection's inner step in the order of the port's
    SASS (the second child's box first, batch.PORT_LOAD_SCHEDULE), -(o * idir) kept in registers as
    nvcc keeps it there, the node pointer and the global stack's row stride re-read from the constant
    bank (per step, and at the step's pop and push). The same arithmetic, so the same hits bit for
    bit, passes and leaves collected; statically the step has 3 ldparam more (traversal region
    65 -> 68 instructions); they are unguarded, so a warp executes exactly 3 more per step (plain:
    rays sit in fixed warps, the same steps lane for lane)."""
    from traversal_programs import batch as BT

    with pytest.raises(ValueError, match="two_operand_minmax"):
        BT.programs(variant, False, True)
    work = _work("default")
    study_prog, port_prog = (BT.programs(variant, True, ps)["collect"] for ps in (False, True))

    def traversal_insts(p):
        return sum(p.regions[i.region] == "traversal" for i in p.instructions())
    assert traversal_insts(study_prog) + 3 == traversal_insts(port_prog) == 68
    assert sum(i.op == "ldparam" and p.params[i.imm] == "n_rays" and p.regions[i.region] == "traversal"
               for p in (port_prog,) for i in p.instructions()) == 2  # the pop's and the push's stride
    for g in (1, 3):
        gen = work.rays(0, g)
        runs = []
        for port in (False, True):
            prog = BT.programs(variant, True, port)["collect"]
            run = BT.trace_batch(Device(SMALL), work.bvh, gen.rays, collect=variant, two_operand_minmax=True,
                                 port_schedule=port)
            check_hits(run, gen, f"batch {variant} port_schedule={port}")
            step = _first_pc(prog, "ld.ro.v4", "traversal", imm=16)  # every step loads the second child's box
            st = run.phase_stats("collect")
            runs.append(dict(tri=run.tri, t=run.t.view(np.uint32), info=run.pass_info,
                             steps=sum(int(s.per_pc["warp_insts"][step]) for s in st),
                             step_lanes=sum(int(s.per_pc["thread_insts"][step]) for s in st),
                             warp_insts=sum(int(s.per_pc["warp_insts"].sum()) for s in st)))
        study, port = runs
        assert np.array_equal(study["tri"], port["tri"]) and np.array_equal(study["t"], port["t"])
        if variant == "plain":
            assert study["info"] == port["info"]
            assert study["step_lanes"] == port["step_lanes"] > 0 and study["steps"] == port["steps"]
            assert port["warp_insts"] - study["warp_insts"] == 3 * port["steps"]


def test_618_port_reciprocal_is_the_correctly_rounded_reciprocal():
    """depth_first._port_reciprocal (the port's range check, branch, MUFU.RCP and Newton step) returns
    1 / x bit for bit, for ordinary x (fast path: every lane takes the branch) and for the slow path's
    zero, denormal, huge and non-finite x; 32 lanes, 2 warps. The fast path is 7 instructions more than
    one frcp: 3 for the check, the branch, and FFMA / FADD / FFMA of the Newton step."""
    from simt_sim.builder import KernelBuilder
    from tests.simt_helpers import launch, out_array

    b = KernelBuilder("rcp")
    i = b.global_thread_id()
    x = b.ld("global", b.imad(i, 4, b.param("x")))
    r = b.reg()
    DF._port_reciprocal(b, x, r, b.mov(-1.0))
    b.st("global", b.imad(i, 4, b.param("out")), r)
    prog = b.build()
    rng = np.random.default_rng(7)
    ordinary = (rng.standard_normal(40) * 10.0 ** rng.integers(-30, 30, 40)).astype(np.float32)
    special = np.array([0.0, -0.0, 1e-40, -3e-39, 1e38, -3e38, np.inf, -np.inf, 2.0 ** -126, 2.0 ** 126,
                        1.5 * 2.0 ** 126, 2.0 ** -125, 1.0, -1.0, 3.0, 7.0, 0.1, 1e-20, 5e30, 2.0 ** -127,
                        1.17e-38, 8.5e37, 4.0, 2.5], np.float32)
    xs = np.concatenate([ordinary, special])
    _, dev, addrs = launch(prog, grid=1, block=64, inputs={"x": xs.view(np.uint32)}, out_words=64)
    with np.errstate(divide="ignore", over="ignore"):
        want = (np.float32(1.0) / xs).view(np.uint32)
    assert np.array_equal(out_array(dev, addrs, 64, np.uint32), want)
    # the fast path: check 3 + branch + frcp + Newton 3 (the slow path's frcp is the one more)
    ops = [ins.op for ins in prog.instructions()]
    first, last = ops.index("iadd"), len(ops) - 1 - ops[::-1].index("ffma")
    assert ops[first:last + 1] == ["iadd", "and", "usetp", "bra", "frcp", "frcp", "ffma", "fneg", "ffma"]


@pytest.mark.parametrize("kernel", ["while_while", "persistent", "batch"])
def test_619_port_triangle_test_is_the_same_traversal(kernel):
    """build_kernel(port_triangle_test=True) / batch.programs(port_triangle_test=True): the ray-triangle
    test as the port's SASS runs it (the IEEE reciprocal's check, branch and Newton step; the third row's
    test predicated on u >= 0 instead of branched over; batch tracing's intersection re-reads the
    triangle pointer per triangle). The same arithmetic: the same hits bit for bit and the same triangle
    tests lane for lane (while-while's and batch's rays sit in fixed warps). Statically the
    intersection region has 9 instructions more (52 -> 61 depth-first, 52 -> 63 batch: + ldparam and
    imad of the pointer): the -1.0 per leaf, the check 3, the branch, the slow path's frcp, the Newton
    step 3, and the third row's branch replaced by one pand."""
    from traversal_programs import batch as BT

    with pytest.raises(ValueError, match="two_operand_minmax"):
        DF.build_kernel(kernel if kernel != "batch" else "while_while", port_triangle_test=True)

    def intersection_insts(p):
        return sum(p.regions[i.region] == "intersection" for i in p.instructions())
    if kernel == "batch":
        progs = [BT.programs("plain", True, True, pt)["intersect"] for pt in (False, True)]
        assert [intersection_insts(p) for p in progs] == [52, 63]
    else:
        progs = [DF.build_kernel(kernel, True, True, port_triangle_test=pt) for pt in (False, True)]
        assert [intersection_insts(p) for p in progs] == [52, 61]
    work = _work("default")
    for g in (1, 3):
        gen = work.rays(0, g)
        runs = []
        for pt, prog in zip((False, True), progs):
            run, stats = _trace_checked(kernel, prog, work, gen, "intersect", f"port_triangle_test={pt}",
                                        port_triangle_test=pt)
            row0 = _first_pc(prog, "ld.ro.v4", "intersection", imm=0)
            runs.append(dict(tri=run.tri, t=run.t.view(np.uint32),
                             tests=sum(int(s.per_pc["thread_insts"][row0]) for s in stats),
                             warp_tests=sum(int(s.per_pc["warp_insts"][row0]) for s in stats)))
        study, port = runs
        assert np.array_equal(study["tri"], port["tri"]) and np.array_equal(study["t"], port["t"])
        if kernel != "persistent":
            assert study["tests"] == port["tests"] > 0 and study["warp_tests"] == port["warp_tests"]


@pytest.mark.parametrize("kernel", ["while_while", "persistent", "batch"])
def test_631_port_ray_setup_is_the_same_traversal(kernel):
    """build_kernel(port_ray_setup=True) / batch.programs(..., port_ray_setup=True): the ray's 1/d as the
    port's SASS computes it, three _port_reciprocal one after another (each a range check, a branch over
    the slow path, MUFU.RCP and the Newton step). The same values, so the same hits bit for bit and the
    same traversal steps lane for lane (while-while's and batch's rays sit in fixed warps). Statically the
    fetch region grows by 1 + 3 x 8 = 25 instructions (the -1.0; per component iadd, and, usetp, bra,
    the slow path's frcp, ffma, fneg, ffma; the fast frcp replaces the old one): while-while 45 -> 70,
    batch collection 64 -> 89; the persistent kernel fetches under a guard, which costs a pnot and two
    pand more per component: 67 -> 67 + 1 + 3 x 11 = 101."""
    from traversal_programs import batch as BT

    def fetch_insts(p):
        return sum(p.regions[i.region] == "fetch" for i in p.instructions())
    if kernel == "batch":
        progs = [BT.programs("plain", True, True, True, rs)["collect"] for rs in (False, True)]
        assert [fetch_insts(p) for p in progs] == [64, 89]
    else:
        progs = [DF.build_kernel(kernel, True, True, True, port_ray_setup=rs) for rs in (False, True)]
        assert [fetch_insts(p) for p in progs] == ([45, 70] if kernel == "while_while" else [67, 101])
    with pytest.raises(ValueError, match="two_operand_minmax"):
        DF.build_kernel("while_while", port_ray_setup=True)
    work = _work("default")
    for g in (1, 3):
        gen = work.rays(0, g)
        runs = []
        for rs, prog in zip((False, True), progs):
            run, stats = _trace_checked(kernel, prog, work, gen, "collect", f"port_ray_setup={rs}",
                                        port_triangle_test=True, port_ray_setup=rs)
            step = _first_pc(prog, "ld.ro.v4", "traversal", imm=0)
            runs.append(dict(tri=run.tri, t=run.t.view(np.uint32),
                             steps=sum(int(s.per_pc["thread_insts"][step]) for s in stats)))
        plain, port = runs
        assert np.array_equal(plain["tri"], port["tri"]) and np.array_equal(plain["t"], port["t"])
        if kernel != "persistent":
            assert plain["steps"] == port["steps"] > 0


@pytest.mark.parametrize("kernel", ["while_while", "persistent"])
def test_632_port_tris_reload_is_the_same_traversal(kernel):
    """build_kernel(..., port_triangle_test=True, port_tris_reload=True): the triangle pointer re-read
    from the constant bank per triangle where the kernel's port does (PORT_TRIS_RELOAD, from the cubin's
    SASS: while-while right after the terminator check, the persistent kernel after the reciprocal).
    2 instructions more in the intersection region (ldparam + imad: 61 -> 63), the same hits and the same
    triangle tests lane for lane (while-while's rays sit in fixed warps)."""
    assert DF.PORT_TRIS_RELOAD[kernel] == {"while_while": "early", "persistent": "after"}[kernel]
    assert set(DF.PORT_TRIS_RELOAD) == set(DF.KERNELS)
    with pytest.raises(ValueError, match="port_triangle_test"):
        DF.build_kernel(kernel, True, True, port_tris_reload=True)
    progs = [DF.build_kernel(kernel, True, True, True, port_tris_reload=rl) for rl in (False, True)]
    assert [sum(p.regions[i.region] == "intersection" for i in p.instructions()) for p in progs] == [61, 63]
    ops = [i.op for i in progs[1].instructions() if progs[1].regions[i.region] == "intersection"]
    brk = ops.index("brk")  # the terminator's break: the early re-read follows it
    assert (ops[brk + 1] == "ldparam") == (kernel == "while_while")
    row0 = _same_hits_counting(kernel, progs, 3, "port_tris_reload",
                               [("ld.ro.v4", "intersection", 0, "thread_insts")])
    if kernel == "while_while":
        assert row0[0] == row0[1] and row0[0][0] > 0


@pytest.mark.parametrize("kernel", ["speculative_1", "dynamic_fetch_50"])
def test_633_port_warp_vote_is_the_same_traversal(kernel):
    """build_kernel(..., port_warp_vote=True): the speculative step's vote as the port's
    __any_sync(__activemask(), ...) runs on sm_90 (VOTE.ANY R, PT, PT; WARPSYNC R; the vote): a ballot of
    a true predicate and a warpsync of it right before the vote.any, the true predicate set once in the
    fetch region. 3 instructions more in all (pset + ballot + warpsync), 2 of them per step, the same hits and
    the same steps lane for lane on a persistent-free kernel; while-while (no postpone slots) is unchanged."""
    args = (True, True, True, True, True)  # two-operand min/max, the port's step, test, ray setup, reload
    progs = [DF.build_kernel(kernel, *args, port_warp_vote=v) for v in (False, True)]
    assert len(progs[1].instructions()) - len(progs[0].instructions()) == 3
    count = (lambda p, region: sum(p.regions[i.region] == region for i in p.instructions()))  # noqa: E731
    assert count(progs[1], "traversal") - count(progs[0], "traversal") == 2
    assert count(progs[1], "fetch") - count(progs[0], "fetch") == 1
    ops = [i.op for i in progs[1].instructions()]
    v = ops.index("vote.any")
    assert ops[v - 2:v + 2] == ["ballot", "warpsync", "vote.any", "brk"]
    ww = [DF.build_kernel("while_while", *args, port_warp_vote=x) for x in (False, True)]
    assert [i.op for i in ww[0].instructions()] == [i.op for i in ww[1].instructions()]
    steps_votes = _same_hits_counting(kernel, progs, 2, "port_warp_vote", [
        ("ld.ro.v4", "traversal", 0, "thread_insts"), ("vote.any", "traversal", None, "warp_insts")])
    if kernel == "speculative_1":  # fixed warps: the same steps and votes
        assert steps_votes[0] == steps_votes[1] and steps_votes[0][1] > 0
