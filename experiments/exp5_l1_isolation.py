"""exp5 check (docs/experiments.md, "Batch tracing at the study's size"): is Fermi's L1 the reason
why dynamic fetch in leaf collection slows batch tracing down on GTX590 at 1024x768, while it
speeds it up on GTX680? Runs plain batch and batch_50 on view 0 of the full-size Sibenik workload
(3 views x 1024x768, generation 2) on the GTX590 preset as it is and with global loads not cached
in L1 (`l1_caches_global=False`, as on Kepler), every run validated exactly, and writes
results/exp5_checks/gtx590_global_l1.json (about 5 CPU-minutes).

    python -m experiments.exp5_l1_isolation [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

KEYS = ("cycles", "mrays_per_s", "warp_insts", "replays", "l1_hit_rate", "l2_hit_rate", "dram_bytes",
        "cycles_by_phase", "validated")


def run(out_path: str) -> dict:
    from simt_sim.config import preset
    from traversal_programs.study import prepare_view, run_kernel

    work = prepare_view("sibenik", 1024, 768, 3, 0)
    out = {"scene": "sibenik", "size": "view 0 of 3 x 1024x768", "generation": 2, "gpu": "GTX590", "runs": {}}
    for kernel in ("batch", "batch_50"):
        for cached in (True, False):
            t0 = time.process_time()
            r = run_kernel(work, kernel, preset("GTX590").with_(l1_caches_global=cached), 2)
            rec = {k: r[k] for k in KEYS if k in r} | {"cpu_s": time.process_time() - t0}
            out["runs"][f"{kernel}/l1_caches_global={cached}"] = rec
            print(kernel, cached, rec["cycles_by_phase"], flush=True)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(out, indent=1))
    os.replace(tmp, out_path)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/exp5_checks/gtx590_global_l1.json")
    run(ap.parse_args().out)
