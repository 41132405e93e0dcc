"""Experiments (experiments/): each configuration writes one JSON record atomically, a re-run
skips it (an interrupted sweep resumes), and the plotting step makes PNG + markdown from the
JSON records alone. Tiny sizes on the default scene (no shared scenes needed)."""
import json
import os

import pytest

from experiments import common, plots, reproduce
from experiments.common import Size

TINY = Size(32, 16, 1)
OVERRIDES = {
    "exp1": {"size": TINY, "scenes": ("default",), "kernels": ("while_while", "dynamic_fetch_25"), "generations": (1,)},
    "exp2": {"size": TINY, "scenes": ("default",), "kernels": ("while_while",), "generations": (1,)},
    "exp3": {"size": TINY, "scene": "default", "kernels": ("while_while", "persistent"), "generations": (1,),
             "gpus": ("GTX680", "H100")},
    "exp4": {"size": TINY, "scene": "default", "generations": (1,)},
    "exp5": {"size": TINY, "scenes": ("default",), "kernels": ("speculative_1", "batch"), "gpus": ("GTX680",),
             "generations": (1,)},
    "exp6": {"size": TINY, "scenes": ("default",), "kernels": ("speculative_1", "breadth_first"),
             "gpus": ("GTX680",), "generations": (1, 2), "sample_packets": 1},
    "exp7": {"size": TINY, "scenes": ("default",), "generations": (1, 3)},
}


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """One sweep of every experiment at the tiny size, in this process (workers=0)."""
    root = tmp_path_factory.mktemp("results")
    rc = reproduce.main(results=str(root), overrides=OVERRIDES, workers=0, progress=False)
    return root, rc


def _users():
    """Modules that simulate (they import run_validated and workload from common)."""
    return [common] + list(reproduce.EXPERIMENTS.values())


def _records(root):
    return {p.relative_to(root).as_posix(): json.loads(p.read_text()) for p in sorted(root.glob("exp*/*.json"))}


def test_701_every_configuration_writes_one_json(swept):
    root, rc = swept
    assert rc == 0
    recs = _records(root)
    jobs = reproduce.plan(list(reproduce.EXPERIMENTS), str(root), overrides=OVERRIDES)
    assert sorted(f"{j.exp}/{j.config}.json" for j in jobs) == sorted(recs)
    # exp1 2 kernels, exp2 3 clocks, exp3 2x2, exp4 cost/simt/diffuse, exp5 2 kernels, exp6 2 kernels x 2 gens,
    # exp7 2 generations
    assert len(recs) == 2 + 3 + 4 + 3 + 2 + 4 + 2
    assert not list(root.rglob(".tmp-*")), "temporary files left behind"
    for name, r in recs.items():
        assert r["status"] == "ok", (name, r.get("error"))
        assert r["width"] == 32 and r["height"] == 16 and r["scene"] == "default"
        if "metrics" in r:
            m = r["metrics"]
            assert "_runs" not in m
            assert m["validated"] is True and m["validation"]["status"] == "exact"
            assert 0 < m["simt_efficiency"]["kernel"] <= 1 and m["mrays_per_s"] > 0
            if r["experiment"] not in ("exp5", "exp6"):  # multi-kernel records hold several launches per view
                assert m["launch"]["warps_per_view"] == [16] or m["launch"]["persistent"]
    ex2 = {r["clock"]: r for r in recs.values() if r["experiment"] == "exp2"}
    assert ex2["core120"]["core_mhz"] == pytest.approx(1.2 * ex2["base"]["core_mhz"])
    assert ex2["mem120"]["dram_mhz"] == pytest.approx(1.2 * ex2["base"]["dram_mhz"])
    assert ex2["core120"]["metrics"]["warp_insts"] == ex2["base"]["metrics"]["warp_insts"]  # same work
    bf2 = next(r for r in recs.values() if r["experiment"] == "exp6" and r["kernel"] == "breadth_first"
               and r["generation"] == 2)
    # one traced packet of 32 rays of the generation (every ray sorted and framed), validated exactly
    assert bf2["rays"] == "packets1" and bf2["metrics"]["rays"] == 32
    assert bf2["metrics"]["breadth_first"]["traced_packets"] == 1 < bf2["metrics"]["breadth_first"]["packets"]
    h100 = next(r for r in recs.values() if r["experiment"] == "exp3" and r["gpu"] == "H100")
    assert h100["metrics"]["launch"]["warp_slots"] == 132 * 64
    simt = next(r for r in recs.values() if r.get("picture") == "warp_simt")
    vals = [v for v in simt["values"] if v is not None]
    assert len(simt["values"]) == 32 * 16 and len(vals) == 32 * 16 and all(0 < v <= 1 for v in vals)
    # per-warp SIMT efficiency weighted by warp instructions is the kernel's K
    assert simt["stats"]["kernel_K"] == pytest.approx(simt["metrics"]["simt_efficiency"]["kernel"])


def test_702_rerun_skips_done_configurations_and_resumes(swept, tmp_path, monkeypatch):
    root, _ = swept
    before = {p: p.stat().st_mtime_ns for p in root.glob("exp*/*.json")}
    calls = []
    for mod in _users():
        monkeypatch.setattr(mod, "run_validated", lambda *a, **k: calls.append(a) or pytest.fail("recomputed"),
                            raising=False)
    out = reproduce.run_jobs(reproduce.plan(list(reproduce.EXPERIMENTS), str(root), overrides=OVERRIDES),
                             workers=0, progress=False)
    assert {s["status"] for s in out} == {"skipped"} and not calls
    assert before == {p: p.stat().st_mtime_ns for p in root.glob("exp*/*.json")}
    monkeypatch.undo()

    # an interrupted sweep: one record missing, one half-written temp file, one error record
    partial = tmp_path / "partial"
    for p in root.glob("exp1/*.json"):
        (partial / "exp1").mkdir(parents=True, exist_ok=True)
        (partial / "exp1" / p.name).write_bytes(p.read_bytes())
    names = sorted(p.name for p in (partial / "exp1").glob("*.json"))
    (partial / "exp1" / names[0]).unlink()
    (partial / "exp1" / ".tmp-abc.json").write_text('{"status": "o')
    err = partial / "exp1" / names[1]
    err.write_text(json.dumps({"status": "error", "error": "ValidationError: ..."}))
    out = reproduce.run_jobs(reproduce.plan(["exp1"], str(partial), overrides=OVERRIDES), workers=0, progress=False)
    ran = sorted(s["config"] + ".json" for s in out if s["status"] == "ok")
    assert ran == names[:2]  # the missing one and the error record, nothing else
    assert json.loads(err.read_text())["status"] == "ok"


def test_703_write_is_atomic(tmp_path, monkeypatch):
    """A failure while writing leaves no record (and no temp file), so the job is redone."""
    job = reproduce.plan(["exp1"], str(tmp_path), overrides=OVERRIDES)[0]
    boom = RuntimeError("disk full")

    def failing_dump(*a, **k):
        raise boom

    monkeypatch.setattr(json, "dump", failing_dump)
    with pytest.raises(RuntimeError):
        common.execute(job)
    monkeypatch.undo()
    assert not job.path.exists() and not list(job.path.parent.glob(".tmp-*"))
    assert not common.is_done(job.path)


def test_704_plots_read_only_json(swept, tmp_path, monkeypatch):
    """Copy only the JSON records elsewhere, forbid any simulation, and plot."""
    root, _ = swept
    dst = tmp_path / "copy"
    for p in root.glob("exp*/*.json"):
        (dst / p.parent.name).mkdir(parents=True, exist_ok=True)
        (dst / p.parent.name / p.name).write_bytes(p.read_bytes())
    import traversal_programs.study as study

    def forbidden(*a, **k):
        raise AssertionError("plotting must not simulate or prepare workloads")

    monkeypatch.setattr(study, "prepare", forbidden)
    monkeypatch.setattr(study, "run_kernel", forbidden)
    for mod in _users():
        monkeypatch.setattr(mod, "run_validated", forbidden, raising=False)
        monkeypatch.setattr(mod, "workload", forbidden, raising=False)
    written = plots.main(dst)
    for exp in ("exp1", "exp2", "exp3", "exp4", "exp5", "exp6", "exp7"):
        table = (dst / exp / "table.md").read_text()
        assert "|" in table and "32x16" in table
        pngs = list((dst / exp).glob("*.png"))
        assert pngs and all(p.stat().st_size > 1000 and p.read_bytes()[:4] == b"\x89PNG" for p in pngs)
        # every image the table links exists
        import re

        for link in re.findall(r"\]\(([^)]+\.png)\)", table):
            assert (dst / exp / link).exists(), link
    summary = (dst / "summary.md").read_text()
    assert dst / "summary.md" in written
    for title in plots.EXPERIMENT_TITLES.values():
        assert title in summary
    assert "H100" in summary and "Underfilled at this size: GTX680 (3% of its warp slots), H100" in summary
    assert len(list((dst / "exp4").glob("*.png"))) == 3


def test_705_near_tie_classification_and_scene_fallback(monkeypatch):
    """A kernel hit a few ulps closer on a real triangle is a near tie; anything else is not."""
    import numpy as np

    from traversal_programs.rays import make_rays
    from traversal_programs.scenes import make_scene

    scene = make_scene(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float64),
                       np.array([[0, 1, 2], [1, 3, 2]]), name="two")
    rays = make_rays(np.array([[0.5, 0.5, 1.0]]), np.array([[0.0, 0.0, -1.0]]))  # through the shared edge
    t_ref = np.float32(1.0)
    t_closer = np.nextafter(t_ref, np.float32(0))
    tie = common.near_tie(scene, rays, 0, float(t_closer), 0, float(t_ref), 1)
    assert tie is not None and tie["ulps_closer"] == 1
    assert common.near_tie(scene, rays, 0, float(t_ref) * 1.001, 0, float(t_ref), 1) is None  # farther: a bug
    assert common.near_tie(scene, rays, 0, 0.5, 0, float(t_ref), 1) is None  # much closer: a bug
    assert common.near_tie(scene, rays, 0, float(t_closer), -1, float(t_ref), 1) is None  # a miss
    far = make_rays(np.array([[5.0, 5.0, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert common.near_tie(scene, far, 0, float(t_closer), 0, float(t_ref), 1) is None  # triangle not hit

    # A short ray far from the origin: the box test's -o/d rounding (4 x 2^-24 x |o_x/d_x|) bounds a
    # tie, not 1e-5 relative: here |o_x/d_x| = 1000.25 / 0.01 ~ 1e5 -> 0.024 at t ~ 0.01, capped at
    # 0.1% of t (1e-5).
    from traversal_programs.bvh import build_bvh
    from traversal_programs.reference import triangle_test
    from traversal_programs.study import slab_rounding_bound

    far_scene = make_scene(np.array([[1000, 0, 0], [1001, 0, 0], [1000, 1, 0], [1001, 1, 0]], np.float64),
                           np.array([[0, 1, 2], [1, 3, 2]]), name="far")
    bvh = build_bvh(far_scene)
    short = make_rays(np.array([[1000.25, 0.25, 0.01]]), np.array([[0.01, 0.01, -1.0]]))
    assert 0.02 < slab_rounding_bound(short[0]) < 0.03
    (t0, hit0), = triangle_test(bvh, short[0], 0)  # the reference's float32 test of triangle 0
    assert hit0 and abs(t0 - 0.01) < 1e-5
    t_ref = t0 + np.float32(5e-6)  # 0.05% farther: beyond 1e-5 relative, within the (capped) bound
    tie = common.near_tie(far_scene, short, 0, float(t0), 0, float(t_ref), 1, bvh)
    assert tie is not None and tie["ulps_closer"] > 500 and tie["bound"] == pytest.approx(1e-3 * t_ref)
    # not the t the reference's own test gives for that triangle: a kernel bug, not a tie
    assert common.near_tie(far_scene, short, 0, float(np.nextafter(t0, np.float32(0))), 0, float(t_ref), 1, bvh) is None
    assert common.near_tie(far_scene, short, 0, float(t0), 0, float(t0) + 5e-5, 1, bvh) is None  # 0.5%: beyond the cap

    import traversal_programs.scenes as scenes

    monkeypatch.setattr(scenes, "shared_scene_path", lambda name: None)
    used, note = common.resolve_scene("sibenik")
    assert used == "default" and "fell back" in note
    assert common.resolve_scene("default") == ("default", None)
    jobs = reproduce.plan(["exp1"], "r", overrides={"exp1": {"size": TINY, "kernels": ("while_while",),
                                                                "generations": (1,)}})
    assert [j.config for j in jobs] == ["default_while_while_g1_1x32x16"]  # both scenes fell back: one job
    assert jobs[0].params["scene_note"] == note


def test_707_check_hits_or_ties_and_the_record_entry():
    """Every validation path (depth-first, batch, breadth-first) goes through check_hits_or_ties:
    exact hits -> no ties; a near tie -> listed with its view; anything else raises."""
    from types import SimpleNamespace

    import numpy as np

    from traversal_programs.bvh import build_bvh
    from traversal_programs.rays import make_rays
    from traversal_programs.reference import triangle_test
    from traversal_programs.scenes import make_scene
    from traversal_programs.study import ValidationError, check_hits_or_ties, validation_summary

    scene = make_scene(np.array([[1000, 0, 0], [1001, 0, 0], [1000, 1, 0], [1001, 1, 0]], np.float64),
                       np.array([[0, 1, 2], [1, 3, 2]]), name="far")
    bvh = build_bvh(scene)
    rays = make_rays(np.array([[1000.25, 0.25, 0.01]] * 2), np.array([[0.01, 0.01, -1.0]] * 2))
    (t0, _), = triangle_test(bvh, rays[0], 0)
    ref = SimpleNamespace(t=np.array([t0, t0 + np.float32(5e-6)], np.float32), tri=np.array([0, 1], np.int32))
    gen = SimpleNamespace(rays=rays, reference=ref)
    exact = SimpleNamespace(t=ref.t.copy(), tri=ref.tri.copy())
    assert check_hits_or_ties(exact, gen, "w", scene, bvh, 3) == []
    tie_run = SimpleNamespace(t=np.array([t0, t0], np.float32), tri=np.array([0, 0], np.int32))  # ray 1: tri 0 closer
    ties = check_hits_or_ties(tie_run, gen, "w", scene, bvh, 3)
    assert [(t["ray"], t["view"], t["kernel_tri"], t["reference_tri"]) for t in ties] == [(1, 3, 0, 1)]
    v = validation_summary(ties, 2)
    assert v["status"] == "near_tie" and v["mismatches"] == ties and "1 of 2 rays" in v["note"]
    assert validation_summary([], 2) == {"status": "exact"}
    miss = SimpleNamespace(t=np.array([t0, np.inf], np.float32), tri=np.array([0, -1], np.int32))  # a lost hit
    with pytest.raises(ValidationError, match="1 rays hit a different triangle"):
        check_hits_or_ties(miss, gen, "w", scene, bvh, 3)


def test_708_size_comparison_reads_the_committed_records():
    """The exp1 size table pairs each full-size record with its default-size one (committed
    results: Sibenik while-while gen 1, T 0.639 at 2x192x128 -> 0.839 at 3x1024x768, spread from
    size_effects.json 1.66 -> 1.11)."""
    from pathlib import Path

    from experiments.size_effects import comparison_table

    text = comparison_table(Path(__file__).resolve().parents[1] / "results")
    row = next(ln for ln in text.splitlines() if ln.startswith("| sibenik | 1 | while_while |"))
    assert "0.639 -> 0.839 (+20.0)" in row and "1.66 -> 1.11" in row
    assert sum(ln.startswith("| conference |") for ln in text.splitlines()) == 21


def test_706_run_validated_equals_run_kernel():
    from simt_sim.config import preset
    from traversal_programs.study import run_kernel

    work = common.workload("default", TINY)
    a = common.run_validated(work, "while_while", preset("GTX680"), 1)
    b = run_kernel(work, "while_while", preset("GTX680"), 1)
    a.pop("_runs"), b.pop("_runs"), a.pop("_views")
    assert a.pop("validation") == {"status": "exact"}
    a.pop("simulator_wall_s"), b.pop("simulator_wall_s")
    assert a == b


def test_707_select_and_sizes():
    assert reproduce.select(None) == ["exp1", "exp2", "exp3", "exp4", "exp5", "exp6", "exp7"]
    assert reproduce.select(["exp3", "exp1_simt_efficiency", "exp3"]) == ["exp3", "exp1"]
    with pytest.raises(ValueError, match="unknown experiment"):
        reproduce.select(["exp9"])
    full = reproduce.plan(["exp1"], "r", full=True)
    assert {j.config.rsplit("_", 1)[1] for j in full} == {"3x1024x768"}
    default = reproduce.plan(list(reproduce.EXPERIMENTS), "r")
    assert all("1024x768" not in j.config for j in default)
    assert os.environ.get("SIMT_SIM_JOBS") or reproduce.default_workers() >= 1


def test_708_compare_scenes_reads_records_only(tmp_path):
    """Scene-against-scene tables from hand-written records (no simulation)."""
    from experiments import compare_scenes

    def metrics(mrays, dram_bytes, ro=0.5):
        return {"ro_hit_rate": ro, "l1_hit_rate": 0.25, "l2_hit_rate": 0.4, "dram_bytes": dram_bytes, "rays": 1000,
                "replays": 300, "warp_insts": 1000, "thread_insts": 2_000_000, "mrays_per_s": mrays,
                "dram_utilization": 0.1, "simt_efficiency": {"kernel": 0.5, "traversal": 0.6, "intersection": 0.3}}

    def write(exp, scene, kernel, gen, m, gpu="GTX680", clock=None):
        d = tmp_path / exp
        d.mkdir(exist_ok=True)
        name = "_".join(str(x) for x in (scene, kernel, gpu, gen, clock or ""))
        rec = {"schema": common.SCHEMA, "experiment": exp, "config": name,  # what makes it a record of ours
               "status": "ok", "scene": scene, "size": "1x8x8", "gpu": gpu, "kernel": kernel, "generation": gen,
               "metrics": m}
        if clock:
            rec["clock"] = clock
        (d / f"{name}.json").write_text(json.dumps(rec))

    # exp5: batch at 10 vs speculative_1 at 20 Mrays/s on the base scene (0.50), 6 vs 15 on the other (0.40)
    for scene, spec, batch, dram in (("a", 20.0, 10.0, 512_000), ("b", 15.0, 6.0, 1_024_000)):
        write("exp5", scene, "speculative_1", 2, metrics(spec, dram))
        write("exp5", scene, "batch", 2, metrics(batch, dram))
    # exp2: base scene +20% core -> +18%, +20% memory -> +1%: core clock; other scene +5% / +12%: memory clock
    for scene, core, mem in (("a", 1.18, 1.01), ("b", 1.05, 1.12)):
        for clock, f in (("base", 1.0), ("core120", core), ("mem120", mem)):
            write("exp2", scene, "while_while", 3, metrics(10.0 * f, 0), clock=clock)
    text = compare_scenes.compare(tmp_path, "a", "b")
    lines = text.splitlines()
    batch = next(line for line in lines if "| batch |" in line)
    # DRAM bytes per ray 512_000 / 1000 = 512 -> 1024; relative performance 10/20 = 0.50 -> 6/15 = 0.40
    assert "| 512 -> 1024 |" in batch and batch.endswith("| 0.50 -> 0.40 |")
    ww = next(line for line in lines if "| while_while | 3 |" in line)
    assert "+18.0% -> +5.0%" in ww and "+1.0% -> +12.0%" in ww
    assert ww.endswith("| core clock (on-chip) -> memory clock (DRAM) |")
    assert "Experiment 1" not in text  # no exp1 records: no table


def test_709_profile_engine_finds_simulates_object_code_in_numbas_cache(tmp_path):
    # profile_engine --lines reads simulate's ELF object out of numba's pickled cache file (the newest
    # engine.simulate-*.nbc): here a stand-in pickle with the object two levels down
    import pickle

    from experiments import profile_engine as PE
    d = tmp_path / "simt_sim_0123"
    d.mkdir()
    obj = b"\x7fELF" + bytes(range(60))
    (d / "engine.simulate-1019.py311.1.nbc").write_bytes(pickle.dumps(("key", [("lib", "object", (obj, 1))])))
    assert PE._object_code(str(tmp_path)) == obj
    (d / "engine.simulate-1019.py311.1.nbc").write_bytes(pickle.dumps(("key", [b"no object"])))
    with pytest.raises(RuntimeError, match="no object code"):
        PE._object_code(str(tmp_path))
    with pytest.raises(SystemExit):
        PE.main(["--lines", "--noinline"])
