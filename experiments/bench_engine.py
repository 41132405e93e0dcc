"""The engine's speed on real work, reported by `simt-sim bench` beside the synthetic kernel:

  speculative_1 on Sibenik (the default scene where Sibenik is absent), generation 3, GTX680
  while_while on the H100 preset, generation 1, with enough rays to fill all 132 SMs

Each runs in timing and in functional-only mode; the figure is simulated warp instructions per
second of host wall time for the launch alone (scene, BVH and rays are prepared first, the
engine is compiled or loaded from numba's cache by a small launch before the timed one). Hits
are validated against the reference, as for every run.

    python -m experiments.bench_engine [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from simt_sim.bench import machine_info
from simt_sim.config import preset
from simt_sim.device import Device
from traversal_programs import depth_first as DF
from traversal_programs.scenes import shared_scene_path
from traversal_programs.study import check_hits, prepare

WORKLOADS = (
    # name, kernel, scene, preset, generation, image size (one view)
    ("speculative_1 sibenik gen3 GTX680", "speculative_1", "sibenik", "GTX680", 3, (256, 192)),
    ("while_while default gen1 H100 (full GPU)", "while_while", "default", "H100", 1, (512, 384)),
)


def prepare_workload(kernel: str, scene: str, generation: int, size: tuple[int, int]):
    """The scene (the default one where the shared scene is absent), the rays of the generation and
    the kernel's program: (work, generation's rays, program)."""
    if scene != "default" and shared_scene_path(scene) is None:
        scene = "default"
    work = prepare(scene, size[0], size[1], 1, 1)
    return work, work.rays(0, generation), DF.build_kernel(kernel)


def run_workload(kernel: str, scene: str, gpu: str, generation: int, size: tuple[int, int]) -> dict:
    work, gen, prog = prepare_workload(kernel, scene, generation, size)
    out = {"kernel": kernel, "scene": work.scene_name, "gpu": gpu, "generation": generation,
           "rays": int(gen.n_rays), "image": list(size)}
    for timing in (True, False):
        dev = Device(preset(gpu), timing=timing)
        DF.trace(dev, kernel, work.bvh, gen.rays[:64], program=prog)  # compile / load the cache
        dev = Device(preset(gpu), timing=timing)
        t0, c0 = time.perf_counter(), time.process_time()
        run = DF.trace(dev, kernel, work.bvh, gen.rays, program=prog)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        check_hits(run, gen, f"bench {kernel}")
        st = run.stats
        occ = st.occupancy
        out["timing" if timing else "functional"] = {
            "wall_s": wall, "cpu_s": cpu, "engine_wall_s": st.engine["wall_s"],
            # per second of CPU time of the whole trace call (upload included): robust on a shared machine
            "warp_insts_per_cpu_s": st.total("warp_insts") / cpu if cpu else 0.0,
            "warp_insts": st.total("warp_insts"), "thread_insts": st.total("thread_insts"),
            "warp_insts_per_s": st.total("warp_insts") / st.engine["wall_s"],
            "thread_insts_per_s": st.total("thread_insts") / st.engine["wall_s"],
            "cycles": st.cycles, "grid": run.grid, "block": run.block,
            "resident_warps_per_sm": occ["blocks_per_sm"] * occ["warps_per_block"],
            "achieved_occupancy": st.achieved_occupancy if timing else None,
        }
    return out


def real_work_bench() -> dict:
    return {"workloads": {name: run_workload(*spec) for name, *spec in WORKLOADS}, "machine": machine_info(),
            "command": "simt-sim bench  (or: python -m experiments.bench_engine)"}


def format_real_work(r: dict) -> str:
    lines = ["real work (launch only; hits validated against the reference):"]
    for name, w in r["workloads"].items():
        for mode in ("timing", "functional"):
            m = w[mode]
            lines.append(f"  {name:44s} {mode:10s}: {m['warp_insts_per_s'] / 1e6:6.2f} M warp inst/s, "
                         f"{m['thread_insts_per_s'] / 1e6:7.2f} M thread inst/s "
                         f"[{m['warp_insts_per_cpu_s'] / 1e6:.2f} per CPU s] ({w['rays']:,} rays, "
                         f"{m['warp_insts']:,} warp insts, {m['engine_wall_s']:.2f} s)")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    r = real_work_bench()
    print(json.dumps(r, indent=1) if args.json else format_real_work(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
