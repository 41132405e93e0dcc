"""What changes between the default size and the study's size, measured on the workloads alone
(no simulation): how coherent a warp's rays are and how many rays a persistent warp refills from.

Per scene and generation, for one view at each size (the first camera of `Size.views`):
- `node_lines_per_ray`, `node_lines_per_warp`: distinct 128-B lines of BVH nodes whose child boxes
  the closest-hit traversal tests (`reference.ray_footprint`), per ray and per group of 32
  consecutive rays (a warp of the non-persistent kernels; the dynamic-fetch kernels hand out
  consecutive rays too). Their ratio, `warp_spread` = lines per warp / lines per ray, is 1 when
  the 32 rays visit the same nodes and 32 when they share none: the divergence a warp step sees.
- `tri_lines_per_ray`, `tri_lines_per_warp`, `tri_spread`: the same for triangle rows.
- `rays_per_persistent_warp`: rays of the view / resident warps of the persistent kernels on
  GTX680 (the exp1 preset; 256 warps of 64-thread blocks at the programs' registers), i.e. how
  many rounds of 32 rays a warp refills from before the pool runs dry.

Writes results/size_effects.json atomically; `python -m experiments.size_effects [RESULTS]`.
`python -m experiments.size_effects --table [RESULTS]` only reads records: it writes
RESULTS/exp1/size_comparison.md, exp1's T / I / K and Mrays/s at both sizes side by side for
every configuration that has an ok record at both, next to the coherence measured here.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from simt_sim.stats import write_json_atomic

from .common import FULL_SIZE, load_results
from .exp1_simt_efficiency import DEFAULT_SIZE


SCENES = ("sibenik", "conference")
RESIDENT_WARPS_GTX680 = 256  # exp1 records' launch.resident_warp_capacity for the persistent kernels


def measure(scene: str, size) -> dict:
    from traversal_programs.reference import ray_footprint
    from traversal_programs.study import prepare_view

    work = prepare_view(scene, size.width, size.height, size.views, 0)
    out = {}
    for gen in (1, 2, 3):
        rays = work.rays(0, gen).rays
        per_warp = ray_footprint(work.bvh, rays, 128, 32)
        per_ray = ray_footprint(work.bvh, rays, 128, 1)
        n = len(rays)
        out[str(gen)] = {
            "rays": n,
            "node_lines_per_ray": per_ray["node_lines_per_group_sum"] / n,
            "node_lines_per_warp": per_warp["node_lines_per_group_sum"] / per_warp["groups"],
            "tri_lines_per_ray": per_ray["tri_lines_per_group_sum"] / n,
            "tri_lines_per_warp": per_warp["tri_lines_per_group_sum"] / per_warp["groups"],
            "rays_per_persistent_warp": n / RESIDENT_WARPS_GTX680,
        }
        o = out[str(gen)]
        o["warp_spread"] = o["node_lines_per_warp"] / o["node_lines_per_ray"]
        o["tri_spread"] = o["tri_lines_per_warp"] / o["tri_lines_per_ray"] if o["tri_lines_per_ray"] else 0.0
    return out


def comparison_table(results: Path) -> str:
    """Markdown: exp1 at the default size against the study's size, from the records alone."""
    eff = json.loads((results / "size_effects.json").read_text()) if (results / "size_effects.json").exists() else None
    records = {r["_file"]: r for r in load_results(results, "exp1")}
    rows = []
    for name, full in records.items():
        if not name.endswith(f"_{FULL_SIZE.label}.json") or full.get("status") != "ok":
            continue
        small = records.get(name.replace(FULL_SIZE.label, DEFAULT_SIZE.label))
        if not small or small.get("status") != "ok":
            continue
        p, mf, ms = full["params"], full["metrics"], small["metrics"]
        rows.append((p["scene"], p["generation"], p["kernel"], ms, mf))
    order = {k: i for i, k in enumerate(("while_while", "speculative_1", "speculative_2", "speculative_3",
                                         "dynamic_fetch_25", "dynamic_fetch_50", "dynamic_fetch_75"))}
    rows.sort(key=lambda r: (r[0], r[1], order.get(r[2], 99)))
    out = [f"exp1 (GTX680): {DEFAULT_SIZE.label} -> {FULL_SIZE.label} rays, per configuration with ok records at "
           "both sizes. T / I / K: SIMT efficiency of traversal, intersection and the whole kernel. Spread: "
           "distinct BVH node lines a warp's 32 rays read / lines one ray reads (1: one path, 32: nothing shared; "
           "view 0, `size_effects.json`).", "",
           "| scene | gen | kernel | T | I | K | Mrays/s | node-line spread |",
           "|---|---:|---|---|---|---|---|---|"]
    for scene, gen, kernel, ms, mf in rows:
        a, b = ms["simt_efficiency"], mf["simt_efficiency"]
        cell = lambda k: f"{a[k]:.3f} -> {b[k]:.3f} ({100 * (b[k] - a[k]):+.1f})"  # noqa: E731
        spread = ""
        if eff and scene in eff["sizes"].get(DEFAULT_SIZE.label, {}):
            spread = (f"{eff['sizes'][DEFAULT_SIZE.label][scene][str(gen)]['warp_spread']:.2f} -> "
                      f"{eff['sizes'][FULL_SIZE.label][scene][str(gen)]['warp_spread']:.2f}")
        out.append(f"| {scene} | {gen} | {kernel} | {cell('traversal')} | {cell('intersection')} | {cell('kernel')} | "
                   f"{ms['mrays_per_s']:.1f} -> {mf['mrays_per_s']:.1f} | {spread} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--table":
        results = Path(argv[1] if len(argv) > 1 else "results")
        text = comparison_table(results)
        (results / "exp1" / "size_comparison.md").write_text(text)
        print(text)
        return 0
    results = Path(argv[0] if argv else "results")
    res = {"note": __doc__.split("\n\n")[0], "sizes": {}}
    t0 = time.process_time()
    for size in (DEFAULT_SIZE, FULL_SIZE):
        res["sizes"][size.label] = {scene: measure(scene, size) for scene in SCENES}
    res["cpu_s"] = time.process_time() - t0
    write_json_atomic(str(results / "size_effects.json"), res)
    for label, scenes in res["sizes"].items():
        for scene, gens in scenes.items():
            for gen, o in gens.items():
                print(f"{label:12s} {scene:10s} g{gen}: node lines/ray {o['node_lines_per_ray']:6.1f}, per warp "
                      f"{o['node_lines_per_warp']:7.1f} (spread {o['warp_spread']:5.2f}); tri spread "
                      f"{o['tri_spread']:5.2f}; rays per persistent warp {o['rays_per_persistent_warp']:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
