"""Where the GPU's instructions go, SASS instruction by SASS instruction (issue 12).

The device step (experiments/gpu_sass_profile.sh, run from the folder that
`gpu_timing_correlation.py pack` makes) profiles every depth-first kernel with Nsight Compute's
SourceCounters (executed warp and thread instructions and sampled stall reasons per SASS
instruction) and with the per-pipe instruction counters. This module turns the exported CSVs into
results/h100/sass_profile.json and compares them with the simulator's programs:

- **Lane grouping of the timed kernels.** The `_count` variants measure step and test SIMT
  efficiency with counters; the timed kernels carry none, so the counters cannot show whether the
  timed binary groups its lanes the same way. Per SASS instruction it can be read directly: the
  slab test's min/max instructions run once per inner-node step and the reciprocal of the ray-
  triangle test once per test, so their executed counts and average active lanes are the timed
  kernel's steps, tests and their SIMT efficiencies.
- **Instruction classes.** SASS opcodes and the simulator's opcodes in the same classes (slab
  min/max, FP32 arithmetic, predicates, integer and address arithmetic, loads, local memory,
  constant loads, reconvergence, branches, votes), per configuration, beside the simulated
  program's counts from a functional run over the same rays.
- **Pipes.** ncu's per-pipe instruction counts and busy cycles (alu, fma, fmaheavy, lsu, ...).

    python experiments/gpu_sass_profile.py parse DIR OUT [--measured M] [--before DIR2] [--simulate CFG ...]
    python experiments/gpu_sass_profile.py report OUT          # markdown tables

DIR holds the tarball's ncu/ folder (src_SCENE_GEN_KERNEL.csv, pipes_SCENE_GEN.csv); DIR2 a run
of the kernels before a change (kept as `before` for comparison).
"""
from __future__ import annotations

import argparse
import collections
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.gpu_timing_correlation import DF_KERNELS, HEIGHT, WIDTH, key, write_json_atomic  # noqa: E402

# SASS opcode (its first dot-separated part) -> class; the simulator's opcodes below map to the same
SASS_CLASSES = {
    "slab_minmax": ("FMNMX",),
    "fp32_arith": ("FFMA", "FMUL", "FADD", "MUFU"),
    "predicate": ("FSETP", "ISETP", "PLOP3"),
    "int_address_move": ("IMAD", "VIADD", "LEA", "IADD3", "LOP3", "SHF", "SEL", "FSEL", "MOV", "HFMA2", "IADD",
                         "IMNMX", "PRMT", "POPC", "FLO"),
    "global_load_store": ("LDG", "STG", "ATOMG", "RED"),
    "local_memory": ("LDL", "STL"),
    "constant_load": ("LDC", "ULDC", "S2R", "S2UR", "CS2R"),
    "reconvergence": ("BSSY", "BSYNC", "WARPSYNC", "BREAK", "BMOV"),
    "branch": ("BRA", "CALL", "RET", "EXIT", "BRX", "JMP"),
    "vote_shuffle": ("VOTE", "VOTEU", "SHFL", "MATCH", "REDUX"),
}
# the simulator's opcodes (isa.OPS names); memory opcodes by prefix: "ld.global" covers its .v2 / .v4
SIM_CLASSES = {
    "slab_minmax": ("imin", "imax", "fmin", "fmax", "imin3", "imax3", "vminmax", "vmaxmin"),
    "fp32_arith": ("ffma", "fmul", "fadd", "fsub", "frcp", "fsqrt", "frsq", "fneg", "fabs"),
    "predicate": ("fsetp", "isetp", "usetp", "pand", "por", "pnot", "pxor", "pset"),
    "int_address_move": ("iadd", "isub", "imad", "imul", "sel", "mov", "and", "or", "xor", "not", "shl", "shr",
                         "sra", "umin", "umax", "popc", "i2f", "f2i", "u2f", "f2u", "nop"),
    "global_load_store": ("ld.global", "ld.ro", "st.global", "atom.global"),
    "local_memory": ("ld.local", "st.local"),
    "constant_load": ("ldparam", "s2r"),
    "reconvergence": ("ssy", "brk", "cont", "bar"),
    "branch": ("bra", "exit"),
    "vote_shuffle": ("vote.any", "vote.all", "ballot", "shfl.idx", "shfl.up", "shfl.down", "shfl.xor"),
}
SCENE_GENS = (("sibenik", 1), ("sibenik", 2), ("sibenik", 3), ("conference", 1), ("conference", 2),
              ("conference", 3))
PIPES = ("adu", "alu", "cbu", "fma", "fmaheavy", "fmalite", "lsu", "uniform", "xu")


def sass_class(op: str) -> str:
    base = op.split(".")[0]
    for c, ops in SASS_CLASSES.items():
        if base in ops:
            return c
    return "other"


def sim_class(op: str) -> str:
    for c, ops in SIM_CLASSES.items():
        if op in ops or any(op.startswith(o + ".") for o in ops if "." in o):
            return c
    return "other"


def load_source_csv(path: Path) -> list[dict]:
    """ncu's source page (SASS view) of one kernel: one dict per SASS instruction with its pc offset,
    opcode, executed warp / thread instructions and sampled stalls. The page lists a kernel once per
    profiled launch; the first listing is taken."""
    rows = list(csv.reader(open(path, newline="")))
    header, out, blocks = None, [], 0
    for r in rows:
        if r and r[0] == "Kernel Name":
            blocks += 1
            if blocks > 1:
                break
            continue
        if r and r[0] == "Address":
            header = {c: i for i, c in enumerate(r)}
            continue
        if header is None or len(r) != len(header):
            continue
        src = r[header["Source"]].strip()
        tok = src.split()
        if not tok:
            continue
        op = tok[1] if tok[0].startswith("@") and len(tok) > 1 else tok[0]
        num = (lambda c: int(float(r[header[c]] or 0)) if c in header and r[header[c]] not in ("", "-") else 0)
        out.append({"pc": int(r[0], 16), "op": op, "warp_insts": num("Instructions Executed"),
                    "thread_insts": num("Thread Instructions Executed"),
                    "samples": num("Warp Stall Sampling (All Samples)"),
                    "stalls": {c[len("stall_"):]: num(c) for c in header if c.startswith("stall_") and "(" not in c}})
    if not out:
        raise ValueError(f"{path}: no SASS rows (not an ncu source-page CSV?)")
    base = out[0]["pc"]
    for o in out:
        o["pc"] -= base
    return out


def step_test_pcs(ins: list[dict]) -> tuple[dict, dict]:
    """The slab test's busiest min/max (once per inner-node step) and the busiest reciprocal (once per
    ray-triangle test: 1 / dz; the ray setup's three run once per ray)."""
    step = max((i for i in ins if i["op"] == "FMNMX"), key=lambda i: i["warp_insts"])
    test = max((i for i in ins if i["op"].startswith("MUFU.RCP")), key=lambda i: i["warp_insts"])
    return step, test


def summarize_kernel(ins: list[dict]) -> dict:
    step, test = step_test_pcs(ins)
    classes = collections.Counter()
    stalls = collections.Counter()
    for i in ins:
        classes[sass_class(i["op"])] += i["warp_insts"]
        stalls.update(i["stalls"])
    tot = sum(classes.values())
    return {"warp_insts": tot, "thread_insts": sum(i["thread_insts"] for i in ins),
            "steps": step["warp_insts"], "step_efficiency": step["thread_insts"] / (32 * step["warp_insts"]),
            "tests": test["warp_insts"], "test_efficiency": test["thread_insts"] / (32 * test["warp_insts"]),
            "classes": dict(sorted(classes.items())), "stall_samples": dict(sorted(stalls.items())),
            "samples": sum(i["samples"] for i in ins)}


def load_pipes_csv(path: Path) -> dict:
    """ncu --page raw rows of one scene-generation's depth-first kernels -> per-kernel pipe counts."""
    rows = list(csv.reader(open(path, newline="")))
    start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
    header = {c: i for i, c in enumerate(rows[start])}
    out = {}
    for r in rows[start + 2:]:
        if len(r) != len(header):
            continue
        name = r[header["Kernel Name"]]
        vals = {}
        for c, i in header.items():
            if c.startswith(("smsp__", "sm__", "gpu__")):
                try:
                    vals[c] = float(r[i].replace(",", ""))
                except ValueError:
                    pass
        out[name] = vals
    return out


def pipe_summary(v: dict) -> dict:
    inst = v.get("smsp__inst_executed.sum", 0.0)
    active = v.get("smsp__cycles_active.sum", 0.0)
    return {"warp_insts": inst, "cycles_active": active,
            "inst_share": {p: v.get(f"smsp__inst_executed_pipe_{p}.sum", float("nan")) / inst for p in PIPES if inst},
            # a pipe's busy cycles per SM sub-partition cycle with a resident warp
            "busy_per_active_cycle": {p: v.get(f"smsp__pipe_{p}_cycles_active.sum", float("nan")) / active
                                      for p in ("alu", "fma", "fmaheavy", "fmalite", "shared") if active}}


def parse_run(folder: Path) -> dict:
    ncu = folder / "ncu" if (folder / "ncu").is_dir() else folder
    out = {"source": {}, "pipes": {}}
    for s, g in SCENE_GENS:
        for k in DF_KERNELS:
            p = ncu / f"src_{s}_{g}_{k}.csv"
            if p.exists():
                out["source"][key(s, g, k)] = summarize_kernel(load_source_csv(p))
        p = ncu / f"pipes_{s}_{g}.csv"
        if p.exists():
            for k, v in load_pipes_csv(p).items():
                if k in DF_KERNELS:
                    out["pipes"][key(s, g, k)] = pipe_summary(v)
    return out


def simulate_classes(cfg: str) -> dict:
    """The simulated program's warp instructions per class over every ray of the configuration, from
    a functional run (the instruction stream does not depend on timing for the kernels whose warps
    hold fixed rays)."""
    from simt_sim.config import preset
    from simt_sim.device import Device
    from traversal_programs import depth_first as DF
    from traversal_programs.study import prepare

    scene, gen, kernel = cfg.split("/")
    w = prepare(scene, WIDTH, HEIGHT, 1, 1)
    r = w.rays(0, int(gen))
    prog = DF.build_kernel(kernel, two_operand_minmax=True)
    dev = Device(preset("H100"), timing=False)
    run = DF.trace(dev, kernel, w.bvh, r.rays, scene_addrs=DF.upload_scene(dev, w.bvh), program=prog)
    wi = run.stats.per_pc["warp_insts"]
    classes = collections.Counter()
    for pc, ins in enumerate(prog.instructions()):
        classes[sim_class(ins.op)] += int(wi[pc])
    return {"warp_insts": int(wi.sum()), "classes": dict(sorted(classes.items())), "mode": "functional",
            "rays": int(r.n_rays)}


def parse(folder: str, out: str, measured: str | None, before: str | None, simulate: list[str], jobs: int = 2) -> None:
    res = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    res["description"] = ("per-SASS-instruction counts (ncu SourceCounters) and per-pipe counters of the "
                          "depth-first kernels on the device's H100; experiments/gpu_sass_profile.py")
    res["classes"] = {"sass": {c: list(v) for c, v in SASS_CLASSES.items()},
                      "simulator": {c: list(v) for c, v in SIM_CLASSES.items()}}
    res["run"] = parse_run(Path(folder))
    if measured:
        m = json.loads(Path(measured).read_text())
        res["run"]["measured_at"] = m["measured_at"]
        res["run"]["count_runs"] = {k: {c: m["configs"][k]["count_run"][c] for c in
                                        ("steps", "step_efficiency", "tests", "test_efficiency")}
                                    for k in res["run"]["source"] if k in m["configs"]}
    if before:
        b = parse_run(Path(before))
        res["before"] = {"note": "the same kernels before gpu_kernels.cu's speculative loop reconverged its lanes "
                                 "with __syncwarp (Volta+ independent thread scheduling left them apart)",
                         "source": b["source"], "pipes": b["pipes"]}
    sim = res.setdefault("simulated", {})
    t0 = time.time()
    with ProcessPoolExecutor(jobs) as ex:
        for cfg, rec in zip(simulate, ex.map(simulate_classes, simulate)):
            sim[cfg] = rec
            print(f"{cfg}: {rec['warp_insts']:,} simulated warp instructions ({time.time() - t0:.0f} s)", flush=True)
    write_json_atomic(out, res)
    print(f"wrote {out}: {len(res['run']['source'])} kernels with source counters, {len(res['run']['pipes'])} with pipes")


def report(path: str) -> str:
    d = json.loads(Path(path).read_text())
    run, cnt = d["run"], d["run"].get("count_runs", {})
    lines = ["| configuration | timed steps / counted | step eff. timed / counted | timed tests / counted | "
             "test eff. timed / counted | before the fix: tests, test eff. |", "|---|---:|---:|---:|---:|---:|"]
    for k, v in run["source"].items():
        c = cnt.get(k)
        if not c:
            continue
        b = d.get("before", {}).get("source", {}).get(k)
        bt = f"{b['tests'] / c['tests']:.2f}x, {b['test_efficiency']:.3f}" if b else "-"
        lines.append(f"| {k} | {v['steps'] / c['steps']:.4f} | {v['step_efficiency']:.3f} / {c['step_efficiency']:.3f} "
                     f"| {v['tests'] / c['tests']:.4f} | {v['test_efficiency']:.3f} / {c['test_efficiency']:.3f} | {bt} |")
    out = ["\n".join(lines)]
    if d.get("simulated"):
        cls = list(SASS_CLASSES) + ["other"]
        rows = ["| configuration | " + " | ".join(cls) + " | total |", "|---|" + "---:|" * (len(cls) + 1)]
        for k, s in d["simulated"].items():
            g = run["source"].get(k)
            if not g:
                continue
            cells = [f"{g['classes'].get(c, 0) / 1e6:.2f} / {s['classes'].get(c, 0) / 1e6:.2f}" for c in cls]
            rows.append(f"| {k} | " + " | ".join(cells) + f" | {g['warp_insts'] / 1e6:.1f} / {s['warp_insts'] / 1e6:.1f} |")
        out.append("Millions of warp instructions, GPU / simulated:\n\n" + "\n".join(rows))
    return "\n\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("parse")
    p.add_argument("folder")
    p.add_argument("out")
    p.add_argument("--measured")
    p.add_argument("--before")
    p.add_argument("--simulate", nargs="*", default=[], help="configurations (scene/gen/kernel) to run functionally")
    p.add_argument("--jobs", type=int, default=2)
    p = sub.add_parser("report")
    p.add_argument("json")
    a = ap.parse_args(argv)
    if a.cmd == "parse":
        parse(a.folder, a.out, a.measured, a.before, a.simulate, a.jobs)
    else:
        print(report(a.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
