"""Where the engine's time goes: a sampling profile of the jitted cycle loop with Linux `perf`.

perf samples numba's JIT code but cannot name it (anonymous memory, no perf map). This script
runs the `simt-sim bench` workload (divergent loop, GTX590, timing mode; `--workload` picks one of the real-work
benchmarks instead, `--functional` the functional-only mode) in a child process that
reports the machine-code address of `engine.simulate` and of every engine and memory unit linked
into it (`library.get_pointer_to_function`), attaches `perf record -e cpu-clock` to it while it
runs the launches, and attributes every sample to the unit whose code holds it.

With `--lines` the engine is compiled with DWARF line tables (NUMBA_DEBUGINFO=1, in a separate numba cache
directory: a cold compile of several minutes) and every sample inside `simulate` is attributed to the
source line its machine code came from (`addr2line` on the object code numba keeps in its cache file).
Inlined units report their own lines, so this is the real build's profile by line; samples in the
called memory levels show as `??`.

With `--noinline` the hot units are compiled as functions of their own (jit.inline_unit without
inline="always", in a separate numba cache directory), so samples land in named units; that
build runs about 2x slower (call overhead), so its shares are indicative. Without it (the real
build, one function) the samples are binned by code address and the hottest stretches printed
as disassembly (`objdump`), to be read against the source.

    python -m experiments.profile_engine [--noinline | --lines] [--blocks 480] [--launches 4] [--out FILE]
        [--workload bench|speculative_1|while_while] [--functional]

Needs `perf`, `objdump` (and for --lines `nm`, `addr2line`) on PATH and permission to attach (perf_event_paranoid <= 1 or root).
"""
from __future__ import annotations

import argparse
import bisect
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _object_code(cache_dir: str) -> bytes:
    """The object code of `engine.simulate` from numba's cache file (the newest index entry's data
    file): numba pickles each compiled library with its ELF object."""
    import glob
    import pickle

    nbc = max(glob.glob(os.path.join(cache_dir, "*", "engine.simulate-*.nbc")), key=os.path.getmtime)

    def walk(o):
        if isinstance(o, bytes) and o[:4] == b"\x7fELF":
            return o
        if isinstance(o, (tuple, list)):
            for x in o:
                r = walk(x)
                if r is not None:
                    return r
        return None
    obj = walk(pickle.loads(Path(nbc).read_bytes()))
    if obj is None:
        raise RuntimeError(f"no object code in {nbc}")
    return obj


def _child(blocks: int, launches: int, info_path: str, workload: str = "bench", timing: bool = True) -> None:
    """Compile, report code addresses, wait for perf, run the launches."""
    import ctypes

    import numba
    import numpy as np

    from simt_sim import engine, memory
    from simt_sim.config import preset

    if workload == "bench":
        from simt_sim.bench import bench_kernel
        from simt_sim.device import Device

        prog = bench_kernel(False)
        dev = Device(preset("GTX590"), timing=timing)
        table = dev.upload(np.arange(1 << 16, dtype=np.uint32) * np.uint32(2654435761))
        out = dev.malloc(4 * blocks * 256)
        args = {"table": table, "out": out, "mask": (1 << 16) - 1}
        dev.launch(prog, 1, 32, args)  # compile or load the cache

        def run_once():
            return dev.launch(prog, blocks, 256, args)
    else:  # one of bench_engine's real-work cases, by kernel name
        from experiments.bench_engine import WORKLOADS, prepare_workload
        from simt_sim.device import Device
        from traversal_programs import depth_first as DF

        spec = next((w for w in WORKLOADS if w[1] == workload), None)
        if spec is None:
            raise SystemExit(f"unknown workload {workload!r}: bench or one of {[w[1] for w in WORKLOADS]}")
        _, kernel, scene, gpu, generation, size = spec
        work, gen, prog = prepare_workload(kernel, scene, generation, size)
        DF.trace(Device(preset(gpu), timing=timing), kernel, work.bvh, gen.rays[:64], program=prog)

        def run_once():
            return DF.trace(Device(preset(gpu), timing=timing), kernel, work.bvh, gen.rays, program=prog).stats
    cres = next(iter(engine.simulate.overloads.values()))
    lib = cres.library
    syms = []
    for mod in (engine, memory):
        for name in dir(mod):
            d = getattr(mod, name)
            if isinstance(d, numba.core.registry.CPUDispatcher):
                for c in d.overloads.values():
                    try:
                        syms.append((lib.get_pointer_to_function(c.fndesc.llvm_func_name), name))
                    except Exception:  # noqa: BLE001 - not linked into simulate's library
                        pass
    entry = lib.get_pointer_to_function(cres.fndesc.llvm_func_name)
    code = ctypes.string_at(entry, 1 << 20)  # the entry's code and what follows it
    Path(info_path + ".bin").write_bytes(code)
    if os.environ.get("NUMBA_DEBUGINFO") == "1":
        Path(info_path + ".o").write_bytes(_object_code(os.environ["NUMBA_CACHE_DIR"]))
    Path(info_path).write_text(json.dumps({"pid": os.getpid(), "entry": entry, "name": cres.fndesc.llvm_func_name,
                                           "symbols": sorted((a, n) for a, n in set(syms) if a)}))
    while not Path(info_path + ".go").exists():
        time.sleep(0.05)
    c0 = time.process_time()
    insts = 0
    for _ in range(launches):
        insts += run_once().total("warp_insts")
    cpu = time.process_time() - c0
    Path(info_path + ".done").write_text(json.dumps({"cpu_s": cpu, "warp_insts": insts}))
    while not Path(info_path + ".end").exists():  # stay alive until perf has stopped: the interpreter's
        time.sleep(0.05)                             # teardown (a full gc) is not the engine's time


def profile(noinline: bool = False, blocks: int = 480, launches: int = 4, workload: str = "bench",
            timing: bool = True, lines: bool = False) -> dict:
    for tool in ("perf", "objdump") + (("nm", "addr2line") if lines else ()):
        if shutil.which(tool) is None:
            raise RuntimeError(f"profile_engine needs `{tool}` on PATH")
    work = Path(tempfile.mkdtemp(prefix="simt-profile-"))
    info = str(work / "info.json")
    env = dict(os.environ)
    if noinline:
        env["SIMT_SIM_NOINLINE"] = "1"
        env["NUMBA_CACHE_DIR"] = str(work / "numba-cache")  # never mix with the inlined build's cache
    elif lines:  # line tables; a cache of its own, kept between runs (the compile takes minutes)
        env["NUMBA_DEBUGINFO"] = "1"
        env["NUMBA_CACHE_DIR"] = str(Path(tempfile.gettempdir()) / "simt-profile-lines-cache")
    child = subprocess.Popen([sys.executable, "-m", "experiments.profile_engine", "--child", info,
                              "--blocks", str(blocks), "--launches", str(launches), "--workload", workload]
                             + ([] if timing else ["--functional"]), env=env,
                             cwd=Path(__file__).resolve().parents[1])
    while not Path(info).exists():
        if child.poll() is not None:
            raise RuntimeError(f"the profiled process exited with {child.returncode} before starting")
        time.sleep(0.5)
    meta = json.loads(Path(info).read_text())
    data = work / "perf.data"
    rec = subprocess.Popen(["perf", "record", "-q", "-e", "cpu-clock", "-F", "2000", "-p", str(meta["pid"]),
                            "-o", str(data)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    time.sleep(1.0)
    Path(info + ".go").write_text("")
    while not Path(info + ".done").exists():
        if child.poll() is not None:
            raise RuntimeError(f"the profiled process exited with {child.returncode} before finishing")
        time.sleep(0.05)
    rec.send_signal(2)
    _, err = rec.communicate(timeout=60)
    Path(info + ".end").write_text("")
    child.wait()
    if not data.exists():
        raise RuntimeError(f"perf record wrote nothing: {err.decode(errors='replace')[-500:]}")
    done = json.loads(Path(info + ".done").read_text())
    ips, where = [], []
    for ln in subprocess.run(["perf", "script", "-i", str(data), "-F", "ip,sym,dso"], capture_output=True,
                             text=True).stdout.splitlines():
        parts = ln.split(None, 1)
        if parts:
            ips.append(int(parts[0], 16))
            where.append(parts[1].strip() if len(parts) > 1 else "")
    entry = meta["entry"]
    syms = [(a, n) for a, n in meta["symbols"]]
    addrs = [a for a, _ in syms]
    by_unit, outside = collections.Counter(), collections.Counter()
    for ip, w in zip(ips, where):
        i = bisect.bisect_right(addrs, ip) - 1
        if i >= 0 and ip - addrs[i] < (1 << 20):
            by_unit[syms[i][1]] += 1
        else:
            by_unit["outside the engine's code"] += 1
            outside[w] += 1
    n = max(1, len(ips))
    res = {"build": "noinline" if noinline else ("inlined, line tables" if lines else "inlined"), "samples": len(ips), "cpu_s": done["cpu_s"],
           "warp_insts_per_cpu_s": done["warp_insts"] / done["cpu_s"],
           "by_unit": {k: v / n for k, v in by_unit.most_common()},
           "outside": {k: v / n for k, v in outside.most_common(12)},  # perf's symbol and object
           "workload": workload, "mode": "timing" if timing else "functional",
           "command": "python -m experiments.profile_engine" + (" --noinline" if noinline else "")
           + (" --lines" if lines else "")
           + f" --workload {workload}" + ("" if timing else " --functional")}
    if lines:
        res["by_line"] = _by_line(Path(info + ".o"), meta["name"], entry, ips)
    elif not noinline:
        res["hot_stretches"] = _hot_stretches(work / "info.json.bin", entry, ips)
    shutil.rmtree(work, ignore_errors=True)
    return res


def _by_line(obj: Path, name: str, entry: int, ips: list, n_top: int = 40) -> dict:
    """Share of all samples per source line of simulate's code (file:line; addr2line's `?` where the
    compiler kept no line); samples outside simulate's own code (the called memory levels, Python) are
    one entry, "outside simulate"."""
    sym = size = None
    for ln in subprocess.run(["nm", "-S", str(obj)], capture_output=True, text=True).stdout.splitlines():
        p = ln.split()
        if len(p) == 4 and p[2] == "T" and p[3] == name:
            sym, size = int(p[0], 16), int(p[1], 16)
    if sym is None:
        raise RuntimeError(f"simulate's symbol is not in {obj}")
    offs = collections.Counter(ip - entry for ip in ips if 0 <= ip - entry < size)
    order = sorted(offs)
    out = subprocess.run(["addr2line", "-e", str(obj), "-a"], input="\n".join(hex(sym + o) for o in order),
                         capture_output=True, text=True).stdout.splitlines()
    where, cur = {}, None
    for ln in out:
        if ln.startswith("0x"):
            cur = int(ln, 16) - sym
        elif cur is not None and cur not in where:
            where[cur] = ln.split(" (discriminator")[0].replace(str(Path(__file__).resolve().parents[1]) + "/", "")
    by = collections.Counter({"outside simulate": len(ips) - sum(offs.values())})
    for o, c in offs.items():
        by[where.get(o, "??:?")] += c
    n = max(1, len(ips))
    return {k: v / n for k, v in by.most_common(n_top)}


def _hot_stretches(code_bin: Path, entry: int, ips: list, n_top: int = 8, window: int = 48) -> list:
    """The hottest runs of `window` instructions of simulate's code, with their disassembly."""
    import re

    asm = subprocess.run(["objdump", "-D", "-b", "binary", "-mi386:x86-64", f"--adjust-vma={entry}",
                          str(code_bin)], capture_output=True, text=True).stdout
    lines = []
    for ln in asm.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\t[0-9a-f ]+\t(.*)", ln)
        if m:
            lines.append((int(m.group(1), 16), m.group(2).strip()))
    addr = [a for a, _ in lines]
    end = entry + code_bin.stat().st_size
    hits = collections.Counter()
    for ip in ips:
        i = bisect.bisect_right(addr, ip) - 1
        if i >= 0 and entry <= ip < end:
            hits[i] += 1
    n = max(1, len(ips))
    per = [hits.get(i, 0) for i in range(len(lines))]
    sums = [(sum(per[i:i + window]), i) for i in range(0, len(lines), window // 4)]
    out, taken = [], []
    for s, i in sorted(sums, reverse=True):
        if any(abs(i - j) < window for j in taken):
            continue
        taken.append(i)
        out.append({"offset": lines[i][0] - entry, "share": s / n,
                    "code": [f"{per[k]:5d}  {lines[k][1]}" for k in range(i, min(i + window, len(lines)))]})
        if len(out) >= n_top:
            break
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--noinline", action="store_true", help="units as separate functions (named samples)")
    ap.add_argument("--lines", action="store_true", help="the real build with line tables: samples per source line")
    ap.add_argument("--blocks", type=int, default=480)
    ap.add_argument("--launches", type=int, default=4)
    ap.add_argument("--workload", default="bench",
                    help="bench (the synthetic kernel) or a real-work kernel of bench_engine: speculative_1, while_while")
    ap.add_argument("--functional", action="store_true", help="functional-only mode instead of timing")
    ap.add_argument("--out", help="write the profile as JSON here")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.blocks, a.launches, a.child, a.workload, not a.functional)
        return 0
    if a.noinline and a.lines:
        ap.error("--noinline and --lines are exclusive")
    res = profile(a.noinline, a.blocks, a.launches, a.workload, not a.functional, a.lines)
    print(f"{res['build']} build: {res['samples']} samples, {res['warp_insts_per_cpu_s'] / 1e6:.2f} M warp "
          f"instructions per CPU second")
    for unit, share in res["by_unit"].items():
        print(f"  {100 * share:5.1f}%  {unit}")
    for w, share in res["outside"].items():
        print(f"          {100 * share:5.1f}%  outside: {w}")
    for where, share in res.get("by_line", {}).items():
        src = ""
        f, _, line = where.rpartition(":")
        if line.isdigit() and (ROOT / f).exists():
            src = (ROOT / f).read_text().splitlines()[int(line) - 1].strip()
        print(f"  {100 * share:5.1f}%  {where:28s} {src}")
    for h in res.get("hot_stretches", []):
        print(f"\n--- simulate+{h['offset']:#x}: {100 * h['share']:.1f}% of samples")
        print("\n".join(h["code"]))
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
