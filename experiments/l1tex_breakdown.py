"""What ncu's L1TEX throughput is made of, for the timed traversal kernels (issue 12).

`l1tex__throughput.avg.pct_of_peak_sustained_elapsed`, which the simulator's L1 stage share is
compared with (gpu_timing_correlation.py, `l1_tag_busy`), is the largest of several L1TEX units'
percentages of peak (the tag stage's requests and sectors, the data pipe's wavefronts, the
miss path...). On bounce rays the simulated stage is busier than that figure (0.61-0.86 against
0.45-0.79), and the mixed chase (l1_latency_bench.py measure-mix) shows the L1 does charge a request
max(lines, words) in one stage. This experiment asks ncu for the breakdown
(`--metrics breakdown:l1tex__throughput...`) of a few kernels, so that the simulated stage can be
compared with the unit that sets the figure, and which unit that is.

    python3 experiments/l1tex_breakdown.py measure OUT.json [--cubin C]   (device machine: ncu, CuPy)
    python3 experiments/l1tex_breakdown.py table results/h100/l1tex_breakdown_h200.json
    python3 experiments/l1tex_breakdown.py simulate results/h100/l1_wavefronts_simulated.json  (CPU)

`simulate` runs depth-first kernels on 8 SMs of the H100 preset with their share of the rays (as the
full-occupancy comparison's 8-SM records) and records the engine's `l1_data_wavefronts` (the L1
data banks' wavefronts) and `l1_tag_lookups` (the distinct lines the presets' stage charges), scaled
to the whole card, beside ncu's wavefronts (timing_ncu.json: L1TEX throughput x elapsed cycles x SMs,
the throughput being the data pipe's wavefronts, as `measure` shows).

The kernels run exactly as in gpu_timing_correlation.py's ncu pass (`ncu-pass`: every depth-first
kernel of the scene and generation, the counting variant first, the profiled ones filtered by name),
with --clock-control none and --cache-control none as there.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

THROUGHPUT = "l1tex__throughput.avg.pct_of_peak_sustained_elapsed"
CONFIGS = (("sibenik", 1), ("sibenik", 3), ("conference", 3))
KERNELS = ("while_while", "if_if")


def parse_raw_csv(text: str) -> dict:
    """ncu --csv --page raw --print-units base -> {kernel name: {metric: float}} (the last launch of a
    name wins; a metric ncu left empty or "n/a" is dropped)."""
    rows = list(csv.reader(text.splitlines()))
    start = next(i for i, r in enumerate(rows) if r and r[0] == "ID")
    header = rows[start]
    out = {}
    for r in rows[start + 2:]:
        if len(r) != len(header):
            continue
        rec = {}
        for h, v in zip(header, r):
            if "__" not in h:
                continue
            try:
                rec[h] = float(v.replace(",", ""))
            except ValueError:
                pass
        out[r[header.index("Kernel Name")]] = rec
    return out


def measure(out_path: str, cubin: str, data_dir: str = "/tmp/gw") -> None:
    import gpu_timing_correlation as G

    G._prepare_data(Path(data_dir))
    version = subprocess.run(["ncu", "--version"], capture_output=True, text=True).stdout.strip().splitlines()[-1]
    res = {"device": None, "ncu": version, "metric": THROUGHPUT, "kernels": list(KERNELS), "configs": {}}
    regex = "regex:^(" + "|".join(KERNELS) + ")$"
    for scene, gen in CONFIGS:
        rep = f"/tmp/l1tex_{scene}_{gen}"
        cmd = ["ncu", "--clock-control", "none", "--cache-control", "none", "-k", regex,
               "--metrics", f"breakdown:{THROUGHPUT},{THROUGHPUT},gpu__time_duration.sum,sm__cycles_elapsed.avg",
               "-f", "-o", rep, sys.executable, str(HERE / "gpu_timing_correlation.py"), "ncu-pass", data_dir, "df",
               scene, str(gen), f"/tmp/l1tex_manifest_{scene}_{gen}.json", "--cubin", cubin]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
        if p.returncode:
            print(p.stdout[-3000:], p.stderr[-3000:], flush=True)
            raise SystemExit(f"ncu failed for {scene} {gen}")
        raw = subprocess.run(["ncu", "--import", rep + ".ncu-rep", "--csv", "--page", "raw", "--print-units", "base"],
                             capture_output=True, text=True, check=True).stdout
        parsed = parse_raw_csv(raw)
        # the units' raw counts: each breakdown percentage's counter summed (a second profile; a name
        # ncu does not count that way only loses the counts)
        sums = sorted({m.replace(".avg.pct_of_peak_sustained_elapsed", ".sum") for r in parsed.values() for m in r
                       if m.endswith(".avg.pct_of_peak_sustained_elapsed") and m != THROUGHPUT})
        cmd2 = cmd[:cmd.index("--metrics") + 1] + [",".join(sums)] + cmd[cmd.index("--metrics") + 2:]
        cmd2[cmd2.index("-o") + 1] = rep + "_sums"
        p2 = subprocess.run(cmd2, capture_output=True, text=True, timeout=240)
        if p2.returncode == 0:
            raw2 = subprocess.run(["ncu", "--import", rep + "_sums.ncu-rep", "--csv", "--page", "raw", "--print-units",
                                   "base"], capture_output=True, text=True, check=True).stdout
            for kernel, rec in parse_raw_csv(raw2).items():
                parsed.setdefault(kernel, {}).update({k: v for k, v in rec.items() if k.endswith(".sum")})
        else:
            print(f"the counts' profile failed: {p2.stdout[-800:]} {p2.stderr[-800:]}", flush=True)
        for kernel, rec in parsed.items():
            res["configs"][f"{scene}/{gen}/{kernel}"] = rec
            top = sorted(((v, m) for m, v in rec.items() if m.endswith(".avg.pct_of_peak_sustained_elapsed")
                          and not m.startswith("l1tex__throughput.")), reverse=True)[:4]
            print(f"{scene}/{gen}/{kernel}: L1TEX {rec.get(THROUGHPUT, float('nan')):.1f}%; "
                  + ", ".join(f"{m} {v:.1f}" for v, m in top), flush=True)
        tmp = out_path + ".tmp"
        Path(tmp).write_text(json.dumps(res, indent=1))
        os.replace(tmp, out_path)
    import cupy as cp

    res["device"] = cp.cuda.runtime.getDeviceProperties(0)["name"].decode()
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


SIM_CONFIGS = (("sibenik", 1, "while_while"), ("sibenik", 2, "while_while"), ("sibenik", 3, "while_while"),
               ("conference", 3, "while_while"))
SIM_SMS = 8


def simulate_wavefronts(scene: str, gen: int, kernel: str, n_sm: int = SIM_SMS) -> dict:
    """One depth-first configuration on n_sm SMs with its share of the rays, as the full-occupancy
    comparison simulates it (gpu_timing_correlation.simulate_one: hits checked): the engine's L1 counts,
    and them scaled to the card's SMs."""
    import gpu_timing_correlation as G

    measured = HERE.parent / "results" / "h100" / "timing_measured.json"
    _, rec = G.simulate_one((scene, gen, kernel, n_sm, str(measured), {}))
    scale = rec["full_sms"] / n_sm
    return {"n_sm": n_sm, "rays": rec["rays"], "validated": rec["validated"], "cycles": int(rec["cycles"]),
            "l1_data_wavefronts": rec["l1_data_wavefronts"], "l1_tag_lookups": rec["l1_tag_lookups"],
            "l1_stage_busy_cycles": rec["l1_stage_busy_cycles"],
            "wavefronts_card": rec["l1_data_wavefronts"] * scale, "lines_card": rec["l1_tag_lookups"] * scale,
            "stage_busy_card": rec["l1_stage_busy_cycles"] * scale}


def ncu_wavefronts(ncu_rec: dict, n_sm: int = 132) -> float:
    """ncu's data-pipe wavefronts of a launch from its L1TEX throughput (% of one wavefront per SM cycle)."""
    return ncu_rec[THROUGHPUT] / 100 * ncu_rec["sm__cycles_elapsed.avg"] * n_sm


def simulate(out_path: str) -> None:
    res = {"preset": "H100", "configs": {}}
    for scene, gen, kernel in SIM_CONFIGS:
        k = f"{scene}/{gen}/{kernel}"
        r = res["configs"][k] = simulate_wavefronts(scene, gen, kernel)
        print(f"{k}: {r['wavefronts_card'] / 1e6:.1f} M wavefronts, {r['lines_card'] / 1e6:.1f} M lines", flush=True)
    tmp = out_path + ".tmp"
    Path(tmp).write_text(json.dumps(res, indent=1))
    os.replace(tmp, out_path)


def table(path: str) -> str:
    """Per kernel the L1TEX units' percentages of peak (the breakdown), largest first."""
    res = json.loads(Path(path).read_text())
    units = sorted({m for r in res["configs"].values() for m in r if m.endswith(".avg.pct_of_peak_sustained_elapsed")
                    and not m.startswith("l1tex__throughput.")})  # one row per unit: its average over the SMs
    out = ["| unit (% of peak) | " + " | ".join(res["configs"]) + " |", "|---|" + "---:|" * len(res["configs"])]
    out.append("| **L1TEX throughput** | " + " | ".join(f"**{r[THROUGHPUT]:.1f}**" for r in res["configs"].values()) + " |")
    key = lambda m: -max(r.get(m, 0.0) for r in res["configs"].values())  # noqa: E731
    for m in sorted(units, key=key):
        out.append(f"| `{m.replace('.avg.pct_of_peak_sustained_elapsed', '')}` | "
                   + " | ".join(f"{r[m]:.1f}" if m in r else "-" for r in res["configs"].values()) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("measure")
    p.add_argument("out")
    p.add_argument("--cubin", default=str(HERE.parent / ".gw" / "gpu_kernels.cubin"))
    p = sub.add_parser("table")
    p.add_argument("results")
    p = sub.add_parser("simulate")
    p.add_argument("out")
    a = ap.parse_args(argv)
    if a.cmd == "measure":
        measure(a.out, a.cubin)
    elif a.cmd == "simulate":
        simulate(a.out)
    else:
        print(table(a.results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
