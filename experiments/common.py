"""Shared machinery of the experiment scripts (exp1.., reproduce.py, sweep.py):

- `Size`: image size and number of camera views of a workload;
- `resolve_scene`: a shared scene, or the default scene with a note when it is absent;
- `run_validated`: one kernel over every view of a workload, hits checked against the
  reference, metrics from `study.summarize` (the loop of `study.run_kernel`, see below), and
  its per-view halves `validated_view` / `summarize_validated`;
- `Job`: one configuration = one JSON record `results/<exp>/<config>.json`; `job_tasks` splits
  it into tasks, `run_task` runs one (in any process), `finish` sums the tasks' parts into the
  record and writes it atomically (`simt_sim.stats.write_json_atomic`); `execute` does all of
  it in this process (experiments/sweep.py does it on a Dask cluster, with the same functions);
- `record_state`: done / error / damaged / foreign / missing, so that a sweep resumes, reruns
  what is not done and never overwrites a file that is not one of our records;
- `load_results`: what the plotting step reads (it reads nothing else).

An experiment module is a small declarative grid plus a task function:
- `plan(results, full, size=None, ...) -> [Job]`, usually one `grid_jobs(...)` call;
- either `compute_view(params, view) -> part` (picklable, None when the view has nothing to
  run) and `combine(params, parts) -> record` (parts in view order): one task per
  (configuration, camera view), so a configuration's views run in parallel;
- or `compute(params) -> record`: one task per configuration;
- `RECORD_KEYS`: keys an "ok" record of the experiment must have (else it is damaged: rerun).

Arrows: experiments -> traversal_programs -> simt_sim.
"""
from __future__ import annotations

import importlib
import itertools
import json
import logging
import math
import os
import socket
import subprocess
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SCHEMA = 1
STATUS_OK = "ok"
STATUS_ERROR = "error"
# Keys of a record that say how long it took and where: they differ between runs of the same
# configuration; everything else in a record depends only on the configuration (`comparable`).
TIMING_KEYS = ("wall_s", "cpu_s", "tasks", "created")
METRICS_TIMING_KEYS = ("simulator_wall_s",)
CANCELLED = "cancelled (another task of this configuration failed)"
log = logging.getLogger("experiments.records")


# ---- sizes and scenes ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Size:
    """A workload size: `views` camera views of `width` x `height` primary rays each."""
    width: int
    height: int
    views: int = 1

    @property
    def label(self) -> str:
        return f"{self.views}x{self.width}x{self.height}"

    @property
    def rays_per_view(self) -> int:
        return self.width * self.height

    def describe(self) -> str:
        v = "view" if self.views == 1 else "views"
        return f"{self.views} {v} x {self.width}x{self.height}"


FULL_SIZE = Size(1024, 768, 3)  # the study's size: 1024x768 rays per view, 3 views


def resolve_scene(name: str) -> tuple[str, str | None]:
    """(scene to use, note or None): a shared scene that is absent falls back to the default
    scene, and the note says so (it goes into every JSON record and table)."""
    from traversal_programs.scenes import SHARED_SCENE_FILES, shared_scene_path

    if name in SHARED_SCENE_FILES and shared_scene_path(name) is None:
        return "default", (f"shared scene {name!r} not found (../shared/scenes or $SIMT_SIM_SCENES): "
                           f"fell back to the procedural default scene")
    return name, None


def workload(scene: str, size: Size, seed: int = 1):
    from traversal_programs.study import prepare

    return prepare(scene, size.width, size.height, size.views, seed)


# CPU seconds this process spent preparing workloads (scene, BVH, rays, reference): a task
# reports its share separately from the simulation (a worker prepares each view once).
PREP_CPU_S = [0.0]


def view_workload(scene: str, size: Size, view: int, seed: int = 1):
    """View `view` of `workload(scene, size, seed)` alone (same camera, rays and reference)."""
    from traversal_programs.study import prepare_view

    c0 = time.process_time()
    try:
        return prepare_view(scene, size.width, size.height, size.views, view, seed)
    finally:
        PREP_CPU_S[0] += time.process_time() - c0


# ---- validated kernel runs ---------------------------------------------------------------------------
from traversal_programs.study import NEAR_TIE_BARY_EPS, NEAR_TIE_REL_T, near_tie  # noqa: E402,F401 (re-exported)


def validated_view(work, v: int, kernel: str, config, generation: int, keep_per_warp: bool = False, prog=None):
    """One view of `run_validated`: a `study.ViewRun` (None if the view has no rays of that
    generation) whose `ties` list the near-tie mismatches; any other mismatch raises
    `study.ValidationError` as `study.run_kernel` does."""
    from simt_sim.device import Device
    from traversal_programs import depth_first as DF
    from traversal_programs.study import ViewRun, check_hits_or_ties

    if kernel not in DF.KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {sorted(DF.KERNELS)}")
    spec = DF.KERNELS[kernel]
    prog = prog or DF.build_kernel(spec)
    gen = work.rays(v, generation)
    if gen.n_rays == 0:
        return None
    view = work.view_ids[v] if work.view_ids else v
    run = DF.trace(Device(config, timing=True), spec, work.bvh, gen.rays, program=prog,
                   keep_per_warp=keep_per_warp)
    where = f"{kernel} on {work.scene_name} view {view} generation {generation}"
    ties = check_hits_or_ties(run, gen, where, work.scene, work.bvh, view)
    return ViewRun(view, work.scene_name, work.width, work.height, work.seed, gen.n_rays, [run.stats], prog.n_regs,
                   len(prog), grid=run.grid, block=run.block, ties=ties, run=run)


def summarize_validated(kernel: str, config, generation: int, views: list, prog=None) -> dict:
    """The metrics of `run_validated` from its views (`validated_view`, in view order)."""
    from traversal_programs.study import ProgramSize, WorkloadInfo, summarize, validation_summary

    if not views:
        raise ValueError(f"generation {generation} has no rays in any view")
    first = views[0]
    info = WorkloadInfo(first.scene_name, first.width, first.height, first.seed, sum(v.rays for v in views))
    prog = prog or ProgramSize(first.registers, first.instructions)
    res = summarize(info, kernel, config, generation, [s for v in views for s in v.stats], prog)
    ties = [t for v in views for t in v.ties]
    res["validation"] = validation_summary(ties, res["rays"])
    if ties:
        res["validated"] = False
    return res


def run_validated(work, kernel: str, config, generation: int, keep_per_warp: bool = False) -> dict:
    """`study.run_kernel` with a diagnosis of mismatches.

    Same loop as `run_kernel` (one Device per view, `depth_first.trace`, `study.check_hits`,
    `study.summarize`), but a view whose hits differ from the reference is not dropped at once:
    if every differing ray is a near tie (`near_tie`), the run is reported with
    `validated = False` and `validation = {"status": "near_tie", "mismatches": [...]}`; any other
    mismatch raises `study.ValidationError` as `run_kernel` does. Exactly matching runs give the
    same dict as `run_kernel` plus `validation = {"status": "exact"}` (tests/test_700 checks it).
    In-process extras: `_runs` (the runs, with hits) and `_views` (`study.ViewRun` per view).
    """
    from traversal_programs import depth_first as DF

    if kernel not in DF.KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {sorted(DF.KERNELS)}")
    prog = DF.build_kernel(DF.KERNELS[kernel])
    views = [vr for v in range(len(work.cameras))
             if (vr := validated_view(work, v, kernel, config, generation, keep_per_warp, prog)) is not None]
    if not views:
        raise ValueError(f"generation {generation} has no rays on {work.scene_name}")
    res = summarize_validated(kernel, config, generation, views, prog)
    res["_runs"] = [v.run for v in views]
    res["_views"] = views
    return res


def launch_info(kernel: str, registers: int, config, views) -> dict:
    """Warps launched per view vs the GPU's warp slots (and how many can be resident)."""
    from traversal_programs import depth_first as DF

    spec = DF.KERNELS[kernel]
    occ = config.occupancy(spec.block, registers, 0)
    slots = config.n_sm * config.max_warps_per_sm
    resident = config.n_sm * occ["blocks_per_sm"] * occ["warps_per_block"]
    warps = [v.grid * (-(-v.block // 32)) for v in views]
    return {"grid_per_view": [v.grid for v in views], "block": views[0].block, "warps_per_view": warps,
            "warp_slots": slots, "resident_warp_capacity": resident,
            "fill": max(warps) / resident if resident else 0.0, "persistent": spec.persistent}


def kernel_record(res: dict, config, views=None) -> dict:
    """The JSON-able part of a run: metrics without the in-process extras, plus launch information."""
    out = {k: v for k, v in res.items() if not k.startswith("_")}
    out["launch"] = launch_info(res["kernel"], res["registers"], config, views if views is not None else res["_views"])
    return out


def grid_jobs(exp: str, module: str, results, size: "Size", scenes, axes: dict, fixed: dict | None = None) -> list:
    """One Job per requested scene and combination of `axes` (name -> values, in the order the
    values appear in the file name `<scene>_<values..>_<size>`; a generation appears as g<N>).
    `fixed` params go into every job; two requested scenes that fall back to the same scene
    give one job each configuration."""
    jobs, seen = [], set()
    for requested in scenes:
        scene, note = resolve_scene(requested)
        for combo in itertools.product(*axes.values()):
            vals = dict(zip(axes, combo))
            parts = [f"g{v}" if k == "generation" else str(v) for k, v in vals.items()]
            config = "_".join([scene, *parts, size.label])
            if config in seen:
                continue
            seen.add(config)
            params = {"scene": scene, "scene_requested": requested, "scene_note": note, **(fixed or {}), **vals,
                      "size": size}
            weight = 1 if vals.get("generation", 1) == 1 else 2
            jobs.append(Job(exp, module, config, params, str(results), cost=size.views * size.rays_per_view * weight))
    return jobs


def run_record(params: dict, config, metrics: dict) -> dict:
    """The record of one configuration: what was run, at which size, and its metrics."""
    size = as_size(params["size"])
    return {"scene": params["scene"], "scene_requested": params["scene_requested"],
            "scene_note": params["scene_note"], "kernel": params["kernel"], "gpu": config.name,
            "generation": params["generation"], "width": size.width, "height": size.height, "views": size.views,
            "size": size.label, "metrics": metrics}


def as_size(size) -> "Size":
    return size if isinstance(size, Size) else Size(**size)


def compute_validated_view(params: dict, view: int, config=None):
    """A sweep task: view `view` of a depth-first configuration on a preset (or the given
    config), validated; a portable `study.ViewRun` (None if the view has no such rays)."""
    from simt_sim.config import preset

    config = config or preset(params["gpu"])
    work = view_workload(params["scene"], as_size(params["size"]), view)
    vr = validated_view(work, 0, params["kernel"], config, params["generation"])
    return vr.portable() if vr is not None else None


def combine_validated(params: dict, views: list, config=None) -> dict:
    """The record of a depth-first configuration from its views' `compute_validated_view`."""
    from simt_sim.config import preset

    config = config or preset(params["gpu"])
    res = summarize_validated(params["kernel"], config, params["generation"], views)
    return run_record(params, config, kernel_record(res, config, views))


# ---- jobs: one configuration = one JSON file ----------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One configuration of an experiment (see the module docstring for what its module provides)."""
    exp: str  # "exp1" ...
    module: str  # "experiments.exp1_simt_efficiency"
    config: str  # file stem, unique within the experiment
    params: dict = field(hash=False, compare=False)
    results: str = "results"
    cost: float = 1.0  # rough simulation cost (rays x generation weight), for ordering and progress

    @property
    def path(self) -> Path:
        return Path(self.results) / self.exp / f"{self.config}.json"

    @property
    def name(self) -> str:
        return f"{self.exp}/{self.config}"


def job_tasks(job: Job) -> list:
    """The tasks of a job: its view indices when its module splits by view (`compute_view`),
    else [None] (one task, `compute`)."""
    mod = importlib.import_module(job.module)
    if hasattr(mod, "compute_view"):
        return list(range(as_size(job.params["size"]).views))
    return [None]


def task_name(job: Job, view) -> str:
    return job.name if view is None else f"{job.name} view {view}"


def run_task(module: str, params: dict, view) -> dict:
    """Run one task of a job in this process (a sweep worker or the client): `compute_view(params,
    view)` or, for view None, `compute(params)`. Never raises for the task's own errors: returns
    {"ok", "part" | "error" + "traceback", "view", "cpu_s", "wall_s", "prep_cpu_s", "worker",
    "code"}; cpu_s is this process's CPU time during the task (a worker runs one task at a time),
    prep_cpu_s the part of it spent preparing workloads (scene, BVH, rays, reference; once per
    view and process)."""
    t0, c0, p0 = time.perf_counter(), time.process_time(), PREP_CPU_S[0]
    out = {"view": view}
    try:
        mod = importlib.import_module(module)
        out["part"] = mod.compute(params) if view is None else mod.compute_view(params, view)
        out["ok"] = True
    except Exception as e:  # reported by name, recorded, retried on the next run; the sweep goes on
        out.update(ok=False, error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8))
    out.update(cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0, prep_cpu_s=PREP_CPU_S[0] - p0,
               worker=f"{socket.gethostname()}:{os.getpid()}", code=git_commit())
    return out


def finish(job: Job, results: list[dict], log_record=None) -> dict:
    """Sum a job's task results (one per task of `job_tasks`, any order) into its record and
    write it atomically. Returns {"exp", "config", "status": "ok" | "error", "wall_s", "cpu_s",
    "error"?}. A failed task makes an error record naming the task(s) (retried next run)."""
    results = sorted(results, key=lambda r: -1 if r["view"] is None else r["view"])
    base = {"schema": SCHEMA, "experiment": job.exp, "config": job.config, "params": _jsonable(job.params),
            **provenance(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    failed = [r for r in results if not r["ok"]]
    if failed:
        named = [r for r in failed if r["error"] != CANCELLED] or failed
        record = {"error": "; ".join(f"{task_name(job, r['view'])}: {r['error']}" for r in named),
                  "traceback": failed[0].get("traceback", ""),
                  "task_errors": [{"view": r["view"], "error": r["error"]} for r in failed]}
        status = STATUS_ERROR
    else:
        try:
            mod = importlib.import_module(job.module)
            parts = [r["part"] for r in results]
            if results[0]["view"] is None:
                record = parts[0]
            else:
                record = mod.combine(job.params, [x for x in parts if x is not None])
            status = STATUS_OK
        except Exception as e:
            record = {"error": f"{job.name}: {type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=8)}
            status = STATUS_ERROR
    tasks = [{k: r[k] for k in ("view", "cpu_s", "wall_s", "prep_cpu_s", "worker", "code") if k in r}
             for r in results]
    timing = {"wall_s": sum(r["wall_s"] for r in results), "cpu_s": sum(r["cpu_s"] for r in results),
              "tasks": tasks}
    write_record(job.path, _jsonable(base | record | {"status": status} | timing))
    out = {"exp": job.exp, "config": job.config, "status": status, "wall_s": timing["wall_s"],
           "cpu_s": timing["cpu_s"]}
    if status == STATUS_ERROR:
        out["error"] = record["error"]
    return out


def execute(job: Job) -> dict:
    """Run one job in this process unless its record is done, task by task, and write the record
    (the serial path; experiments/sweep.py runs the same tasks on a Dask cluster).
    Returns `finish`'s summary, or status "skipped"."""
    if record_state(job)[0] == "done":
        return {"exp": job.exp, "config": job.config, "status": "skipped", "wall_s": 0.0, "cpu_s": 0.0}
    return finish(job, [run_task(job.module, job.params, v) for v in job_tasks(job)])


_GIT = None


def git_commit() -> str:
    global _GIT
    if _GIT is None:
        try:
            root = Path(__file__).resolve().parent.parent
            rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                                 timeout=10).stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "simt_sim",
                                    "traversal_programs"], cwd=root, capture_output=True, text=True,
                                   timeout=10).stdout.strip()
            _GIT = (rev + ("+dirty" if dirty else "")) if rev else "unknown"
        except (OSError, subprocess.SubprocessError):
            _GIT = "unknown"
    return _GIT


def provenance() -> dict:
    """What made a record: the package version (always known, also after `pip install .`) and
    the git commit of the source tree ("unknown" outside a checkout). Every record has both."""
    import simt_sim

    return {"simt_sim_version": simt_sim.__version__, "simt_sim_commit": git_commit()}


def version_warning(jobs) -> str | None:
    """A warning when done records that a sweep would reuse (skip) were made by another
    package version than this one (or by one that did not record its version), else None."""
    import simt_sim

    versions = {}
    for j in jobs:
        if is_done(j.path):
            try:
                with open(j.path) as f:
                    v = json.load(f).get("simt_sim_version")
            except (OSError, ValueError, AttributeError):
                continue
            if v != simt_sim.__version__:
                versions[v] = versions.get(v, 0) + 1
    if not versions:
        return None
    reused = sum(is_done(j.path) for j in jobs)
    which = ", ".join(f"{v or 'unrecorded'}: {n}" for v, n in sorted(versions.items(), key=lambda x: (x[0] is None, x[0] or "")))
    return (f"{sum(versions.values())} of {reused} records to be reused were made by another simt-sim version "
            f"({which}; this is {simt_sim.__version__}); they are reused as they are: delete them (or use another "
            f"--results directory) to recompute them with this version")


# ---- record states: what a sweep does with the file at a job's path ----------------------------------
def record_keys(exp: str) -> tuple:
    """Keys an ok record of experiment `exp` must hold (its module's RECORD_KEYS)."""
    from . import reproduce

    mod = reproduce.EXPERIMENTS.get(exp)
    return tuple(getattr(mod, "RECORD_KEYS", ())) if mod else ()


def record_state(where, required=None) -> tuple[str, str | None]:
    """(state, reason) of the file at a job's path (or a path: experiment and configuration are
    then its folder and stem). States:
    - "missing": no file;
    - "done": our record, status ok, with the experiment's RECORD_KEYS;
    - "error": our error record (rerun);
    - "damaged": our record, but ok without a required key or with an unknown status (rerun,
      named in a warning, overwritten: it is ours);
    - "foreign": not a record of ours (not JSON, not a JSON object, or without our schema /
      experiment / configuration): rerun, named in a warning, and never overwritten
      (`write_record` moves it aside first)."""
    if isinstance(where, Job):
        path, exp, config = where.path, where.exp, where.config
    else:
        path = Path(where)
        exp, config = path.parent.name, path.stem
    if not path.exists():
        return "missing", None
    try:
        with open(path) as f:
            rec = json.load(f)
    except UnicodeDecodeError:
        return "foreign", "not a text file"
    except ValueError as e:
        return "foreign", f"not JSON ({e})"
    except OSError as e:
        return "foreign", f"unreadable ({e.strerror or e})"
    if not isinstance(rec, dict):
        return "foreign", f"a JSON {type(rec).__name__}, not a record"
    if rec.get("schema") != SCHEMA or rec.get("experiment") != exp or rec.get("config") != config:
        return "foreign", (f"not a simt-sim record of {exp}/{config} (schema {rec.get('schema')!r}, experiment "
                           f"{rec.get('experiment')!r}, configuration {rec.get('config')!r})")
    status = rec.get("status")
    if status == STATUS_ERROR:
        return "error", rec.get("error")
    if status != STATUS_OK:
        return "damaged", f"unknown status {status!r}"
    missing = [k for k in (record_keys(exp) if required is None else required) if k not in rec]
    if missing:
        return "damaged", f"status ok but no {', '.join(repr(k) for k in missing)}"
    return "done", None


def is_done(where) -> bool:
    """A configuration is done when its file is our complete ok record (`record_state`)."""
    return record_state(where)[0] == "done"


def write_record(path: Path, data: dict) -> None:
    """Write a record atomically; a file at `path` that is not a record of ours is first moved
    aside to `<name>.not-a-record[.N]` (never overwritten), with a warning naming both."""
    from simt_sim.stats import write_json_atomic

    path = Path(path)
    if path.exists() and record_state(path, required=())[0] == "foreign":
        keep = path.with_name(path.name + ".not-a-record")
        n = 1
        while keep.exists():
            keep = path.with_name(f"{path.name}.not-a-record.{n}")
            n += 1
        os.replace(path, keep)
        log.warning(f"{path}: not a simt-sim record; moved to {keep.name} before writing the new record")
    write_json_atomic(str(path), data)


def comparable(record: dict) -> dict:
    """A record without what varies between runs of the same configuration (timings, workers,
    creation time): two sweeps of the same code must give equal `comparable` records however
    the work was split."""
    out = {k: v for k, v in record.items() if k not in TIMING_KEYS and not k.startswith("_")}
    if isinstance(out.get("metrics"), dict):
        out["metrics"] = {k: v for k, v in out["metrics"].items() if k not in METRICS_TIMING_KEYS}
    return out


def _jsonable(x):
    """Plain JSON types (NaN/inf -> None, numpy -> Python)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return f if math.isfinite(f) else None
    if isinstance(x, Size):
        return {"width": x.width, "height": x.height, "views": x.views}
    return x


# ---- reading results (the plotting step reads only these) ---------------------------------------------
def load_results(results, exp: str) -> list[dict]:
    """Every complete record of `results/<exp>/*.json` (done or error, by file name); hidden
    temporary files are excluded, and damaged or foreign files are skipped with a warning that
    names them (a sweep reruns those configurations)."""
    d = Path(results) / exp
    out = []
    for p in sorted(d.glob("*.json")):
        if p.name.startswith("."):
            continue
        state, reason = record_state(p)
        if state not in ("done", "error"):
            log.warning(f"{p}: skipped ({state}: {reason})")
            continue
        with open(p) as f:
            rec = json.load(f)
        rec["_file"] = p.name
        out.append(rec)
    return out
