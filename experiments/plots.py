"""The plotting step: reads ONLY the JSON records under results/<exp>/ and writes PNG figures,
results/<exp>/table.md per experiment and results/summary.md collecting every table.

    python -m experiments.plots [results]      # (simt-sim reproduce runs it at the end)

One matplotlib style (`STYLE`, `KERNEL_COLORS`) for every chart. Records of different sizes
(the default size and --full) are kept apart: every table and figure is per size.
Cell marks: a dagger = the run's hits differ from the reference in a few near-tie rays (see the
record's `validation`), a cross = the configuration failed (error in its record).
"""
from __future__ import annotations

import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .common import STATUS_OK, load_results

EXPERIMENT_TITLES = {
    "exp1": "Experiment 1: SIMT efficiency T / I / K (study Table 1)",
    "exp2": "Experiment 2: limiter analysis, +20% core vs +20% memory clock (study Figure 4)",
    "exp3": "Experiment 3: simulated performance per GPU preset",
    "exp4": "Experiment 4: heat maps and diffuse rendering",
    "exp5": "Experiment 5: batch tracing vs monolithic kernels (study Tables 2-4, time breakdown)",
    "exp6": "Experiment 6: breadth-first packet tracing and its over-fetching (Garanzha & Loop 2010)",
    "exp7": "Experiment 7: intersection candidate set size (study Figure 3)",
}
GEN_NAMES = {1: "primary", 2: "2nd generation", 3: "3rd generation"}
TIE = "\u2020"  # dagger
FAIL = "\u2717"  # cross

PALETTE = ["#1b5e9e", "#e07b1a", "#2f9e44", "#c92a2a", "#7048e8", "#8d6e63", "#d6336c", "#495057", "#0c8599",
           "#a9a9a9"]
KERNEL_ORDER = ("while_while", "if_if", "speculative_1", "speculative_2", "speculative_3", "persistent",
                "dynamic_fetch_warp", "dynamic_fetch_25", "dynamic_fetch_50", "dynamic_fetch_75",
                "batch", "batch_warp", "batch_25", "batch_50", "breadth_first", "breadth_first_all")
KERNEL_COLORS = dict(zip(KERNEL_ORDER, PALETTE + ["#1b5e9e", "#e07b1a", "#2f9e44", "#c92a2a", "#7048e8", "#d6336c"]))
GPU_ORDER = ("GT540M", "GTX590", "GTX680", "H100")
STYLE = {
    "figure.dpi": 110, "savefig.dpi": 110, "savefig.bbox": "tight",
    "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8, "xtick.labelsize": 8,
    "ytick.labelsize": 8, "axes.grid": True, "axes.grid.axis": "y", "grid.alpha": 0.3, "grid.linestyle": "-",
    "axes.spines.top": False, "axes.spines.right": False, "axes.axisbelow": True,
}  # plus axes.prop_cycle = PALETTE (set in _pyplot)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from cycler import cycler

    style = dict(STYLE, **{"axes.prop_cycle": cycler(color=PALETTE)})
    plt.rcParams.update(style)
    return plt


def _save(fig, path: Path) -> Path:
    plt = _pyplot()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# ---- helpers ----------------------------------------------------------------------------------------------
def md_table(headers, rows, align=None) -> str:
    align = align or ["---"] + ["---:"] * (len(headers) - 1)
    lines = ["| " + " | ".join(str(h) for h in headers) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _ok(r) -> bool:
    return r.get("status") == STATUS_OK


def _mark(r) -> str:
    if r is None:
        return ""
    if not _ok(r):
        return FAIL
    return TIE if r["metrics"].get("validation", {}).get("status") == "near_tie" else ""


def _fmt(r, value, fmt="{:.3f}") -> str:
    if r is None:
        return "-"
    if not _ok(r):
        return FAIL
    return fmt.format(value(r)) + _mark(r)


def _kernel_sort(names):
    return sorted(names, key=lambda k: (KERNEL_ORDER.index(k) if k in KERNEL_ORDER else 99, k))


def _by_size(records):
    groups = defaultdict(list)
    for r in records:
        groups[r.get("size") or r["config"].rsplit("_", 1)[-1]].append(r)
    return dict(sorted(groups.items(), key=lambda kv: _size_key(kv[0])))


def _size_key(label: str):
    try:
        v, w, h = (int(x) for x in label.split("x"))
        return (v * w * h, label)
    except ValueError:
        return (0, label)


def _size_words(label: str) -> str:
    try:
        v, w, h = (int(x) for x in label.split("x"))
    except ValueError:
        return label
    return f"{v} view{'s' if v != 1 else ''} x {w}x{h} rays"


def _notes(records) -> list[str]:
    notes = []
    for n in sorted({r.get("scene_note") or (r.get("params") or {}).get("scene_note") for r in records} - {None}):
        notes.append(f"- Note: {n}.")
    ties = [r for r in records if _ok(r) and r.get("metrics", {}).get("validation", {}).get("status") == "near_tie"]
    if ties:
        notes.append(f"- {TIE} hits differ from the reference traversal in a few near-tie rays (the kernel reports a "
                     f"triangle that the reference's own triangle test hits at exactly the kernel's t, closer than "
                     f"the reference's hit by less than the box test's rounding: two coplanar triangles, whose "
                     f"second leaf the reference culled by its rounded box entry; docs/experiments.md, "
                     f"'Validation'); every other ray matches bit for bit. Affected: " +
                     "; ".join(f"{r['config']} ({_tie_words(r)})" for r in ties) + ".")
    bad = [r for r in records if not _ok(r)]
    if bad:
        notes.append(f"- {FAIL} failed: " + "; ".join(f"{r['config']}: {r.get('error', '?')}" for r in bad) + ".")
    return notes


def _tie_words(r) -> str:
    mm = r["metrics"]["validation"]["mismatches"]
    return f"{len(mm)} of {r['metrics']['rays']:,} rays, <= {max(m['ulps_closer'] for m in mm)} ulps"


def _index(records, *keys):
    return {tuple(r.get(k) for k in keys): r for r in records}


def _scenes(records):
    order = ("sibenik", "conference", "museum", "default")
    return sorted({r["scene"] for r in records}, key=lambda s: (order.index(s) if s in order else 9, s))


def _gens(records):
    return sorted({r["generation"] for r in records if r.get("generation")})


def _wall(records) -> float:
    return sum(r.get("wall_s", 0.0) for r in records)


def _time_note(records) -> str:
    """Task time of the records: wall time and, for records with per-task times, CPU time."""
    timed = [r for r in records if "cpu_s" in r]
    cpu = sum(r["cpu_s"] for r in timed)
    tasks = sum(len(r.get("tasks", [])) for r in timed)
    text = f"- Simulation wall time of these records: {_wall(records):.0f} s (sum over tasks)"
    if timed:
        text += (f"; CPU time {cpu:.0f} s" + (f" = {cpu / 3600:.2f} CPU-hours" if cpu >= 360 else "") +
                 f" in {tasks} tasks" + ("" if len(timed) == len(records) else f" ({len(timed)} of "
                                                                              f"{len(records)} records timed)"))
    return text + "."


# ---- experiment 1 -------------------------------------------------------------------------------------------
def plot_exp1(results: Path) -> str | None:
    records = load_results(results, "exp1")
    failed = [r for r in records if not _ok(r)]
    records = [r for r in records if _ok(r)]  # error records are listed below the tables, not plotted
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp1']}", "",
           "SIMT efficiency = active lanes / (32 x warp instructions) of the region: T = traversal "
           "(inner-node steps), I = intersection (leaf loops and ray-triangle tests), K = whole kernel "
           "(warp execution efficiency). Counters summed over the views before dividing. GPU preset "
           f"{records[0].get('gpu', 'GTX680')}.", ""]
    for size, recs in _by_size(records).items():
        idx = _index(recs, "scene", "kernel", "generation")
        gens = _gens(recs)
        kernels = _kernel_sort({r["kernel"] for r in recs})
        scenes = _scenes(recs)
        out += [f"## {_size_words(size)}", ""]
        for scene in scenes:
            rays = {g: next((r["metrics"]["rays"] for r in recs if _ok(r) and r["scene"] == scene
                             and r["generation"] == g), None) for g in gens}
            out += [f"### {scene}", "", "rays per generation (all views): " +
                    ", ".join(f"gen {g}: {rays[g]:,}" if rays[g] else f"gen {g}: -" for g in gens), ""]
            headers = ["kernel"] + [f"gen {g} {x}" for g in gens for x in ("T", "I", "K")]
            rows = []
            for k in kernels:
                row = [k]
                for g in gens:
                    r = idx.get((scene, k, g))
                    for reg in ("traversal", "intersection", "kernel"):
                        row.append(_fmt(r, lambda r, reg=reg: r["metrics"]["simt_efficiency"][reg]))
                rows.append(row)
            out += [md_table(headers, rows), ""]
        png = _figure_exp1(results / "exp1" / f"simt_efficiency_{size}.png", recs, scenes, kernels, gens, size)
        out += [f"![SIMT efficiency]({png.name})", ""]
        out += _notes(recs) + [_time_note(recs), ""]
    if failed:
        out += ["## Failed configurations (error records, not shown above)", ""]
        out += [f"- `{r.get('config', r.get('_file'))}`: {str(r.get('error', ''))[:300]}" for r in failed] + [""]
    return "\n".join(out)


def _figure_exp1(path, recs, scenes, kernels, gens, size):
    plt = _pyplot()
    idx = _index(recs, "scene", "kernel", "generation")
    regions = (("traversal", "T (traversal)"), ("intersection", "I (intersection)"), ("kernel", "K (kernel)"))
    fig, axes = plt.subplots(len(scenes), 3, figsize=(11, 2.8 * len(scenes) + 0.6), squeeze=False, sharey=True,
                             layout="constrained")
    width = 0.8 / max(1, len(kernels))
    for i, scene in enumerate(scenes):
        for j, (reg, title) in enumerate(regions):
            ax = axes[i][j]
            for n, k in enumerate(kernels):
                vals = []
                for g in gens:
                    r = idx.get((scene, k, g))
                    vals.append(r["metrics"]["simt_efficiency"][reg] if r is not None and _ok(r) else np.nan)
                ax.bar(np.arange(len(gens)) + (n - (len(kernels) - 1) / 2) * width, vals, width,
                       color=KERNEL_COLORS.get(k), label=k)
            ax.set_xticks(np.arange(len(gens)), [f"gen {g}" for g in gens])
            ax.set_ylim(0, 1)
            ax.set_title(f"{scene}: {title}")
            if j == 0:
                ax.set_ylabel("SIMT efficiency")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(kernels), frameon=False)
    fig.suptitle(f"SIMT efficiency per generation, GTX680, {_size_words(size)}")
    return _save(fig, path)


# ---- experiment 2 -------------------------------------------------------------------------------------------
def limiter(core_gain: float, mem_gain: float) -> str:
    """Classify from the relative gains (0.2 = +20%) of +20% core and +20% memory clock."""
    if max(core_gain, mem_gain) < 0.03:
        return "neither"
    if core_gain >= 2 * mem_gain:
        return "core clock (on-chip)"
    if mem_gain >= 2 * core_gain:
        return "memory clock (DRAM)"
    return "mixed"


def plot_exp2(results: Path) -> str | None:
    records = load_results(results, "exp2")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp2']}", "",
           "Simulated Mrays/s with default clocks, +20% core clock (`core_mhz x 1.2`) and +20% memory clock "
           "(`dram_mhz x 1.2`); the gains are relative to the default clocks. Limiter: *core clock (on-chip)* when "
           "the core clock gains at least twice what the memory clock gains: instruction issue and every on-chip "
           "latency (ALU, L1, read-only cache, shared memory and, on this preset, L2) scale with the core clock; "
           "*memory clock (DRAM)* the other way round; *mixed* in between; *neither* when both gain under 3%. "
           "DRAM util. = achieved / peak DRAM bandwidth, issue util. = issue slots / (cycles x SMs x schedulers), "
           "both at default clocks. Single runs: differences of 1-2% are within the run-to-run variation that "
           "a changed clock ratio causes through a different warp interleaving.", ""]
    for size, recs in _by_size(records).items():
        idx = _index(recs, "scene", "kernel", "generation", "clock")
        gens = _gens(recs)
        kernels = _kernel_sort({r["kernel"] for r in recs})
        scenes = _scenes(recs)
        out += [f"## {_size_words(size)}", ""]
        for scene in scenes:
            out += [f"### {scene}", ""]
            rows = []
            for k in kernels:
                for g in gens:
                    b, c, m = (idx.get((scene, k, g, clk)) for clk in ("base", "core120", "mem120"))
                    row = [k, g, _fmt(b, lambda r: r["metrics"]["mrays_per_s"], "{:.1f}"),
                           _fmt(c, lambda r: r["metrics"]["mrays_per_s"], "{:.1f}"),
                           _fmt(m, lambda r: r["metrics"]["mrays_per_s"], "{:.1f}")]
                    if all(x is not None and _ok(x) for x in (b, c, m)):
                        base = b["metrics"]["mrays_per_s"]
                        gc = c["metrics"]["mrays_per_s"] / base - 1
                        gm = m["metrics"]["mrays_per_s"] / base - 1
                        cfg = b["metrics"]["config"]
                        issue = b["metrics"]["issue_slots"] / (b["metrics"]["cycles"] * cfg["n_sm"] * cfg["n_schedulers"])
                        row += [f"{100 * gc:+.1f}%", f"{100 * gm:+.1f}%", f"{b['metrics']['dram_utilization']:.2f}",
                                f"{issue:.2f}", limiter(gc, gm)]
                    else:
                        row += ["-"] * 5
                    rows.append(row)
            out += [md_table(["kernel", "gen", "Mrays/s default", "+20% core", "+20% memory", "core gain",
                              "memory gain", "DRAM util.", "issue util.", "limiter"], rows,
                             ["---", "---:", "---:", "---:", "---:", "---:", "---:", "---:", "---:", "---"]), ""]
        png = _figure_exp2(results / "exp2" / f"limiter_{size}.png", recs, scenes, kernels, gens, size)
        out += [f"![limiter analysis]({png.name})", ""]
        out += _notes(recs) + [_time_note(recs), ""]
    return "\n".join(out)


def _figure_exp2(path, recs, scenes, kernels, gens, size):
    plt = _pyplot()
    idx = _index(recs, "scene", "kernel", "generation", "clock")
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.5 * len(scenes), 3.6), squeeze=False, sharey=True,
                             layout="constrained")
    groups = [(k, g) for k in kernels for g in gens]
    for i, scene in enumerate(scenes):
        ax = axes[0][i]
        for n, (clk, label, color) in enumerate((("core120", "+20% core clock", PALETTE[0]),
                                                 ("mem120", "+20% memory clock", PALETTE[1]))):
            vals = []
            for k, g in groups:
                b, r = idx.get((scene, k, g, "base")), idx.get((scene, k, g, clk))
                ok = b is not None and r is not None and _ok(b) and _ok(r)
                vals.append(r["metrics"]["mrays_per_s"] / b["metrics"]["mrays_per_s"] if ok else np.nan)
            ax.bar(np.arange(len(groups)) + (n - 0.5) * 0.38, vals, 0.38, color=color, label=label)
        ax.axhline(1.0, color="0.3", lw=0.8)
        ax.axhline(1.2, color="0.3", lw=0.8, ls="--")
        ax.set_xticks(np.arange(len(groups)), [f"{k.replace('dynamic_fetch_', 'df ').replace('while_while', 'ww')}\ngen {g}"
                                               for k, g in groups])
        ax.set_ylim(0.95, 1.25)
        ax.set_title(scene)
        if i == 0:
            ax.set_ylabel("performance relative to default clocks")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, frameon=False)
    fig.suptitle(f"Limiter analysis on GTX680 ({_size_words(size)}); dashed line = +20%")
    return _save(fig, path)


# ---- experiment 3 -------------------------------------------------------------------------------------------
def plot_exp3(results: Path) -> str | None:
    records = load_results(results, "exp3")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp3']}", "",
           "Simulated Mrays/s = rays / (cycles / core clock), per GPU preset and ray generation.", ""]
    for size, recs in _by_size(records).items():
        idx = _index(recs, "gpu", "kernel", "generation")
        gens = _gens(recs)
        kernels = _kernel_sort({r["kernel"] for r in recs})
        gpus = sorted({r["gpu"] for r in recs}, key=lambda g: GPU_ORDER.index(g) if g in GPU_ORDER else 9)
        scene = ", ".join(_scenes(recs))
        out += [f"## {scene}, {_size_words(size)}", ""]
        for g in gens:
            rows = [[k] + [_fmt(idx.get((gpu, k, g)), lambda r: r["metrics"]["mrays_per_s"], "{:.1f}") for gpu in gpus]
                    for k in kernels]
            out += [f"### {GEN_NAMES.get(g, g)} rays (generation {g})", "", md_table(["kernel"] + gpus, rows), ""]
        out += ["### Warps launched vs warp slots", ""]
        rows = []
        for gpu in gpus:
            mine = [r for r in recs if r["gpu"] == gpu and _ok(r)]
            if not mine:
                continue
            np_ = [r for r in mine if not r["metrics"]["launch"]["persistent"]]
            pe = [r for r in mine if r["metrics"]["launch"]["persistent"]]
            L = mine[0]["metrics"]["launch"]
            w_np = max((max(r["metrics"]["launch"]["warps_per_view"]) for r in np_), default=0)
            w_pe = max((max(r["metrics"]["launch"]["warps_per_view"]) for r in pe), default=0)
            res_cap = max(r["metrics"]["launch"]["resident_warp_capacity"] for r in mine)
            rows.append([gpu, f"{w_np:,}", f"{w_pe:,}", f"{L['warp_slots']:,}", f"{res_cap:,}",
                         f"{100 * w_np / L['warp_slots']:.0f}%"])
        out += [md_table(["GPU", "warps launched (non-persistent, largest generation)", "warps launched (persistent)",
                          "warp slots (SMs x warps/SM)", "resident warps at the kernels' occupancy",
                          "launched / slots"], rows), ""]
        under = [row[0] for row in rows if int(row[1].replace(",", "")) < int(row[4].replace(",", ""))]
        if under:
            pct = {row[0]: row[5] for row in rows}
            out += [f"- Underfilled at this size: {', '.join(f'{g} ({pct[g]} of its warp slots)' for g in under)}. "
                    f"Fewer warps are launched than can be resident at once, so these Mrays/s measure the latency "
                    f"of a partly idle GPU, not its throughput. Use `--full` (or a larger size) for throughput.", ""]
        png = _figure_exp3(results / "exp3" / f"performance_{size}.png", recs, gpus, kernels, gens, scene, size)
        out += [f"![performance]({png.name})", ""]
        out += _notes(recs) + [_time_note(recs), ""]
    return "\n".join(out)


def _figure_exp3(path, recs, gpus, kernels, gens, scene, size):
    idx = _index(recs, "gpu", "kernel", "generation")

    def value(gpu, k, g):
        r = idx.get((gpu, k, g))
        return r["metrics"]["mrays_per_s"] if r is not None and _ok(r) else np.nan
    return _bars_per_gpu(path, gpus, kernels, gens, [("", value)], "simulated Mrays/s",
                         f"Simulated performance, {scene}, {_size_words(size)}")


def _bars_per_gpu(path, gpus, kernels, gens, rows, ylabel, title, reference_line=None):
    """One panel per GPU and row, bars per kernel grouped by generation (shared by exp3 and
    exp5). `rows`: (label, value(gpu, kernel, generation)) per row of panels (exp5: a scene)."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(rows), len(gpus), figsize=(3.6 * len(gpus), 3.4 * len(rows) + 0.4), squeeze=False,
                             layout="constrained")
    width = 0.8 / max(1, len(kernels))
    for j, (label, value) in enumerate(rows):
        for i, gpu in enumerate(gpus):
            ax = axes[j][i]
            for n, k in enumerate(kernels):
                ax.bar(np.arange(len(gens)) + (n - (len(kernels) - 1) / 2) * width, [value(gpu, k, g) for g in gens],
                       width, color=KERNEL_COLORS.get(k), label=k)
            if reference_line is not None:
                ax.axhline(reference_line, color="black", lw=0.8)
            ax.set_xticks(np.arange(len(gens)), [f"gen {g}" for g in gens])
            ax.set_title(f"{label}: {gpu}" if label else gpu)
            if i == 0:
                ax.set_ylabel(ylabel)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=(len(kernels) + 1) // 2, frameon=False)
    fig.suptitle(title)
    return _save(fig, path)


# ---- experiment 4 -------------------------------------------------------------------------------------------
def plot_exp4(results: Path) -> str | None:
    from traversal_programs.render import save_heatmap, save_image

    records = load_results(results, "exp4")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp4']}", ""]
    for size, recs in _by_size(records).items():
        ok = [r for r in recs if _ok(r)]
        costs = [np.array([np.nan if v is None else v for v in r["values"]]) for r in ok if r["picture"] == "cost"]
        cost_max = float(np.nanpercentile(np.concatenate(costs), 99.5)) if costs else None
        out += [f"## {', '.join(_scenes(recs))}, view 0, {size.split('x', 1)[1]} pixels", ""]
        rows = []
        order = {"diffuse": 0, "cost": 1, "warp_simt": 2}
        for r in sorted(ok, key=lambda r: (order.get(r["picture"], 9), r.get("generation") or 0)):
            values = np.array([np.nan if v is None else v for v in r["values"]], dtype=np.float64)
            png = results / "exp4" / f"{r['config']}.png"
            if r["picture"] == "diffuse":
                save_image(np.nan_to_num(values).reshape(r["height"], r["width"]), png)
                stats = ""
            else:
                vmax = r.get("vmax", cost_max if r["picture"] == "cost" else None)
                save_heatmap(values, r["width"], r["height"], png, r["label"], cmap=r.get("cmap", "inferno"),
                             vmin=r.get("vmin", 0.0), vmax=vmax)
                s = r["stats"]
                if r["picture"] == "cost":
                    stats = (f"mean {s['mean']:.1f} (inner {s['inner_mean']:.1f} + leaves {s['leaves_mean']:.1f}), "
                             f"max {s['max']:.0f}; {s['rays']:,} rays; colour scale 0..{cost_max:.0f} "
                             f"(99.5th percentile of all generations)")
                else:
                    stats = (f"{s['warps']:,} warps: mean {s['mean']:.3f}, min {s['min']:.3f}, max {s['max']:.3f}; "
                             f"kernel K {s['kernel_K']:.3f}" + _mark(r))
            rows.append([r["label"], stats, f"![{r['config']}]({png.name})"])
        out += [md_table(["picture", "statistics", "image"], rows, ["---", "---", "---"]), ""]
        out += _notes(recs) + [_time_note(recs), ""]
    return "\n".join(out)


# ---- experiment 5 -------------------------------------------------------------------------------------------
def plot_exp5(results: Path) -> str | None:
    records = load_results(results, "exp5")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp5']}", "",
           "Batch tracing = leaf collection, compaction and intersection kernels looped by the host "
           "(traversal_programs/batch.py); `batch_warp` / `batch_25` / `batch_50` use persistent leaf "
           "collection refilled per warp / below 25% / below 50% active lanes. Every run validated exactly.", ""]
    for size, recs in _by_size(records).items():
        gens = _gens(recs)
        kernels = _kernel_sort({r["kernel"] for r in recs})
        gpus = sorted({r["gpu"] for r in recs}, key=lambda g: GPU_ORDER.index(g) if g in GPU_ORDER else 9)
        scenes = _scenes(recs)
        by_scene = {scene: _index([r for r in recs if r["scene"] == scene], "gpu", "kernel", "generation")
                    for scene in scenes}
        out += [f"## {_size_words(size)}", ""]
        for scene in scenes:
            out += [f"### {scene}", ""] + _exp5_tables(by_scene[scene], gpus, kernels, gens)
            out += _pass_table([r for r in recs if r["scene"] == scene], gpus, kernels, gens)
        png = _figure_exp5(results / "exp5" / f"batch_{size}.png", by_scene, gpus, kernels, gens, size)
        out += [f"![batch vs monolithic]({png.name})", ""]
        out += _notes(recs) + [_time_note(recs), ""]
    return "\n".join(out)


def _pass_table(recs, gpus, kernels, gens) -> list[str]:
    """Leaf collection pass by pass (summed over views), on one GPU (GTX590 when present)."""
    with_passes = [r for r in recs if _ok(r) and r["metrics"].get("pass_info")]
    if not with_passes:
        return []
    gpu = "GTX590" if any(r["gpu"] == "GTX590" for r in with_passes) else gpus[0]
    rows = []
    for k in (k for k in kernels if k.startswith("batch")):
        for g in gens:
            r = next((r for r in with_passes if r["gpu"] == gpu and r["kernel"] == k and r["generation"] == g), None)
            if r is None:
                continue
            per_pass = {}
            for view in r["metrics"]["pass_info"]:
                for i, pinfo in enumerate(view):
                    acc = per_pass.setdefault(i, defaultdict(float))
                    for key in ("active", "collected", "full", "traversal_warp_insts", "traversal_thread_insts",
                                "collect_cycles"):
                        acc[key] += pinfo[key]
                    acc["limit"] = max(acc["limit"], pinfo["limit"])
            cycles = sum(r["metrics"]["cycles_by_phase"].values()) or 1
            for i, acc in sorted(per_pass.items()):
                wi = acc["traversal_warp_insts"]
                rows.append([k, str(g), str(i), f"{int(acc['active']):,}", str(int(acc["limit"])),
                             f"{acc['collected'] / acc['active']:.2f}", f"{100 * acc['full'] / acc['active']:.0f}%",
                             f"{acc['traversal_thread_insts'] / (32 * wi):.3f}" if wi else "-",
                             f"{100 * acc['collect_cycles'] / cycles:.1f}%"])
    return [f"#### Leaf collection pass by pass ({gpu})", "",
            "Per pass: rays active at its start, the per-pass candidate limit, leaves collected per active ray, "
            "rays whose slice filled up (the rest finished their traversal), traversal SIMT efficiency of the "
            "leaf-collection kernel, and its cycles as a share of all batch-tracing cycles.", "",
            md_table(["kernel", "gen", "pass", "active rays", "limit", "leaves / ray", "slice full", "T",
                      "collect cycles"], rows), ""]



def _exp5_tables(idx, gpus, kernels, gens) -> list[str]:
    """Tables 2-4 and the time breakdown of one scene; idx: (gpu, kernel, generation) -> record."""
    def rel(gpu, k, g):
        r, base = idx.get((gpu, k, g)), idx.get((gpu, "speculative_1", g))
        if r is None or base is None or not (_ok(r) and _ok(base)):
            return "-"
        return f"{r['metrics']['mrays_per_s'] / base['metrics']['mrays_per_s']:.2f}"
    heads = ["kernel"] + [f"{gpu} gen {g}" for gpu in gpus for g in gens]
    rows = [[k] + [rel(gpu, k, g) for gpu in gpus for g in gens] for k in kernels if k != "speculative_1"]
    out = ["#### Performance relative to speculative while-while (study Table 2)", "",
           md_table(heads, rows), "",
           "Speculative while-while itself, Mrays/s: " + ", ".join(
               f"{gpu} gen {g} {idx[(gpu, 'speculative_1', g)]['metrics']['mrays_per_s']:.1f}"
               for gpu in gpus for g in gens if (gpu, "speculative_1", g) in idx
               and _ok(idx[(gpu, "speculative_1", g)])), ""]
    eff = lambda part: (lambda r: r["metrics"]["simt_efficiency"][part])  # noqa: E731
    for part, title in (("traversal", "SIMT efficiency of traversal: leaf collection vs monolithic (study Table 3)"),
                        ("intersection", "SIMT efficiency of intersection: monolithic vs batch (study Table 4)")):
        rows = [[k] + [_fmt(idx.get((gpu, k, g)), eff(part)) for gpu in gpus for g in gens] for k in kernels]
        out += [f"#### {title}", "", md_table(heads, rows), ""]
    rows = []
    for gpu in gpus:
        for k in (k for k in kernels if k.startswith("batch")):
            for g in gens:
                r = idx.get((gpu, k, g))
                if r is None or not _ok(r):
                    continue
                ph = r["metrics"].get("cycles_by_phase", {})
                tot = sum(ph.values()) or 1
                rows.append([gpu, k, str(g), *(f"{100 * ph.get(p, 0) / tot:.0f}%" for p in ("collect", "compact", "intersect")),
                             str(max(r["metrics"].get("passes", [0])))])
    out += ["#### Time breakdown of batch tracing (share of simulated cycles)", "",
            md_table(["GPU", "kernel", "gen", "leaf collection", "compaction", "intersection", "passes"], rows), ""]
    return out


def _figure_exp5(path, by_scene, gpus, kernels, gens, size):
    def ratio_of(idx):
        def ratio(gpu, k, g):
            r, base = idx.get((gpu, k, g)), idx.get((gpu, "speculative_1", g))
            ok = r is not None and base is not None and _ok(r) and _ok(base)
            return r["metrics"]["mrays_per_s"] / base["metrics"]["mrays_per_s"] if ok else np.nan
        return ratio
    return _bars_per_gpu(path, gpus, [k for k in kernels if k != "speculative_1"], gens,
                         [(scene, ratio_of(idx)) for scene, idx in by_scene.items()],
                         "performance / speculative while-while",
                         f"Batch tracing vs monolithic, {_size_words(size)}", reference_line=1.0)


# ---- experiment 7 -------------------------------------------------------------------------------------------
def plot_exp7(results: Path) -> str | None:
    records = load_results(results, "exp7")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp7']}", "",
           "Intersection candidate set = the leaves a ray pierces from its origin to its first hit (all leaves "
           "pierced for a miss), from the reference traversal; share of rays per set size, the last column "
           "summing the tail. One camera view per scene; no simulation (independent of the GPU model).", ""]
    for size, recs in _by_size(records).items():
        ok = [r for r in recs if _ok(r)]
        out += [f"## {_size_words(size)}", ""]
        tail = max((r["tail"] for r in ok), default=10)
        headers = ["scene", "gen", "rays"] + [str(k) for k in range(tail)] + [f">={tail}", "< 4", "< 8", "mean", "max"]
        rows = []
        idx = _index(recs, "scene", "generation")
        scenes, gens = _scenes(recs), _gens(recs)
        for scene in scenes:
            for g in gens:
                r = idx.get((scene, g))
                if r is None:
                    continue
                if not _ok(r):
                    rows.append([scene, g, FAIL] + [""] * (tail + 5))
                    continue
                n = r["rays"] or 1
                rows.append([scene, g, f"{r['rays']:,}"] + [f"{100 * c / n:.1f}%" for c in r["histogram"]] +
                            [f"{100 * r['fraction_below_4']:.1f}%", f"{100 * r['fraction_below_8']:.1f}%",
                             f"{r['mean']:.2f}", r["max"]])
        out += [md_table(headers, rows), ""]
        png = _figure_exp7(results / "exp7" / f"candidates_{size}.png", [r for r in ok], scenes, gens, size)
        out += [f"![candidate set sizes]({png.name})", ""]
        out += _notes(recs) + [_time_note(recs), ""]
    return "\n".join(out)


def _figure_exp7(path, recs, scenes, gens, size):
    plt = _pyplot()
    idx = _index(recs, "scene", "generation")
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.0), squeeze=False, sharey=True)
    for ax, scene in zip(axes[0], scenes):
        width = 0.8 / max(1, len(gens))
        tail = 10
        for i, g in enumerate(gens):
            r = idx.get((scene, g))
            if r is None:
                continue
            tail = r["tail"]
            frac = np.array(r["histogram"], np.float64) / max(1, r["rays"])
            x = np.arange(len(frac)) + (i - (len(gens) - 1) / 2) * width
            ax.bar(x, 100 * frac, width, label=f"gen {g} ({GEN_NAMES.get(g, g)}): < 4: {100 * r['fraction_below_4']:.1f}%, "
                                              f"< 8: {100 * r['fraction_below_8']:.1f}%")
        ax.set_xticks(range(tail + 1), [str(k) for k in range(tail)] + [f"{tail}+"])
        ax.set_xlabel("leaves in the candidate set")
        ax.set_title(f"{scene}, {_size_words(size)}")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    axes[0][0].set_ylabel("rays (%)")
    return _save(fig, path)


# ---- experiment 6 -------------------------------------------------------------------------------------------
BF_STAGE_NAMES = (("sort", "ray sort"), ("frustum", "frusta"), ("traversal", "traversal"),
                  ("leaf_sort", "leaf lists"), ("intersection", "intersection"))


WORK = "\u2021"  # double dagger: a work ratio, not simulated time


def _sampled(r) -> bool:
    return r is not None and str(r.get("rays", "all")) != "all"


def _insts_per_ray(r) -> float:
    """Warp instructions per ray; for a breadth-first packet sample, the sort and frustum stages
    (which process every ray) per ray of the generation plus the rest per traced ray."""
    m = r["metrics"]
    if not _sampled(r):
        return m["warp_insts"] / m["rays"]
    st = m["breadth_first"]["stages"]
    every = st["sort"]["warp_insts"] + st["frustum"]["warp_insts"]
    return every / m["rays_in_generation"] + (m["warp_insts"] - every) / m["rays"]


def plot_exp6(results: Path) -> str | None:
    records = load_results(results, "exp6")
    if not records:
        return None
    out = [f"# {EXPERIMENT_TITLES['exp6']}", "",
           "Breadth-first = hash / sort / frustum / level-by-level traversal / intersection kernels "
           "(traversal_programs/breadth_first.py). Depth-first work = the reference traversal of the same rays "
           "(what while-while does). For generations 2 and 3 breadth-first sorts and frames every ray but "
           "traverses and intersects a sample of packets (see docs/experiments.md); the other kernels trace the "
           "whole generation. Every run validated exactly.", ""]
    for size, recs in _by_size(records).items():
        idx = _index(recs, "scene", "gpu", "kernel", "generation")
        gens, scenes = _gens(recs), _scenes(recs)
        kernels = _kernel_sort({r["kernel"] for r in recs})
        gpus = sorted({r["gpu"] for r in recs}, key=lambda g: GPU_ORDER.index(g) if g in GPU_ORDER else 9)
        samples = sorted({(r["generation"], r["metrics"]["rays"], r["metrics"].get("rays_in_generation"))
                          for r in recs if _ok(r) and _sampled(r) and r["scene"] == scenes[0]})
        out += [f"## {_size_words(size)}", ""]
        if samples:
            out += [f"Breadth-first sample ({scenes[0]}): " + ", ".join(
                f"gen {g}: {n:,} of {tot:,} rays" for g, n, tot in samples) + ".", ""]

        def rel(scene, gpu, k, g):
            r, base = idx.get((scene, gpu, k, g)), idx.get((scene, gpu, "speculative_1", g))
            if r is None or base is None or not (_ok(r) and _ok(base)):
                return np.nan, False
            if _sampled(r):  # speculative's warp instructions per ray / breadth-first's
                return _insts_per_ray(base) / _insts_per_ray(r), True
            return r["metrics"]["mrays_per_s"] / base["metrics"]["mrays_per_s"], False

        def cell(scene, gpu, k, g):
            v, work = rel(scene, gpu, k, g)
            return "-" if np.isnan(v) else f"{v:.3g}" + (WORK if work else "")
        heads = ["kernel"] + [f"{gpu} gen {g}" for gpu in gpus for g in gens]
        for scene in scenes:
            rows = [[k] + [cell(scene, gpu, k, g) for gpu in gpus for g in gens] for k in kernels
                    if k != "speculative_1"]
            base = [f"{gpu} gen {g} {idx[(scene, gpu, 'speculative_1', g)]['metrics']['mrays_per_s']:.1f}"
                    for gpu in gpus for g in gens if (scene, gpu, "speculative_1", g) in idx
                    and _ok(idx[(scene, gpu, "speculative_1", g)])]
            out += [f"### {scene}: performance relative to speculative while-while", "", md_table(heads, rows), "",
                    "Speculative while-while, Mrays/s: " + ", ".join(base) + ".", ""]
        if any(_sampled(r) for r in recs):
            out += [f"{WORK} a sampled breadth-first run: the ratio of warp instructions per ray (speculative "
                    f"while-while's / breadth-first's), a throughput proxy; the sample's own simulated time is "
                    f"latency-bound (a few packets on the GPU).", ""]
        rows = []
        for scene in scenes:
            for g in gens:
                r = next((idx.get((scene, gpu, "breadth_first", g)) for gpu in gpus
                          if _ok(idx.get((scene, gpu, "breadth_first", g), {}))), None)
                spec = next((idx.get((scene, gpu, "speculative_1", g)) for gpu in gpus
                             if _ok(idx.get((scene, gpu, "speculative_1", g), {}))), None)
                if r is None:
                    continue
                m = r["metrics"]["breadth_first"]["overfetch"]
                wi = _insts_per_ray(r)
                wi_s = _insts_per_ray(spec) if spec else np.nan
                rows.append([scene, str(g), f"{r['metrics']['rays']:,}",
                             f"{m['bf_inner_per_ray']:.0f} / {m['df_inner_per_ray']:.1f} ({m['overfetch_inner']:.0f}x)",
                             f"{m['bf_leaves_listed_per_ray']:.0f} / {m['df_leaves_per_ray']:.2f} "
                             f"({m['overfetch_leaves_listed']:.0f}x)",
                             f"{m['bf_leaves_visited_per_ray']:.0f}",
                             f"{m['bf_tri_tests_per_ray']:.2f} / {m['df_tri_tests_per_ray']:.2f}",
                             f"{100 * m['bf_redundant_tri_share']:.0f}% / {100 * m['df_redundant_tri_share']:.0f}%",
                             f"{wi:.0f} / {wi_s:.1f} ({wi / wi_s:.0f}x)"])
        out += ["### Over-fetching per ray: breadth-first / depth-first", "",
                md_table(["scene", "gen", "rays", "inner nodes fetched", "leaves fetched (in packet lists)",
                          "leaves looked at (box tests)", "ray-triangle tests", "redundant tests",
                          "warp insts per ray (vs speculative)"], rows), "",
                "Inner nodes fetched = the packet's (packet, node) visits x its rays, per ray; leaves fetched = "
                "entries of the packet's leaf list x its rays; leaves looked at = list entries a ray box-tested "
                "before its early exit; redundant = ray-triangle tests outside the ray's intersection candidate "
                "set (the leaves it pierces before its hit). Counted by the engine (node fetch, record fetch, "
                "triangle fetch instructions); depth-first = the reference traversal's counts of the same rays.", ""]
        rows = []
        for scene in scenes:
            for gpu in gpus:
                for g in gens:
                    r = idx.get((scene, gpu, "breadth_first", g))
                    if r is None or not _ok(r):
                        continue
                    bf = r["metrics"]["breadth_first"]
                    rows.append([scene, gpu, str(g), *(f"{100 * bf['stages'][st]['cycle_share']:.0f}%"
                                                       for st, _ in BF_STAGE_NAMES),
                                 f"{bf['packets']:,}", str(max(bf['levels_per_view'])),
                                 f"{bf['stages']['intersection']['simt_efficiency']:.2f}"])
        out += ["### Breadth-first time per stage (share of simulated cycles)", "",
                md_table(["scene", "GPU", "gen", *(n for _, n in BF_STAGE_NAMES), "packets", "levels",
                          "SIMT eff. of intersection"], rows), ""]
        png = _figure_exp6(results / "exp6" / f"breadth_first_{size}.png", idx, scenes, gpus, kernels, gens, size)
        out += [f"![breadth-first vs depth-first]({png.name})", ""]
        out += _notes(recs) + [f"- Simulation wall time of these records: {_wall(recs):.0f} s.", ""]
    return "\n".join(out)


def _figure_exp6(path, idx, scenes, gpus, kernels, gens, size):
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.9), squeeze=False, layout="constrained")
    groups = [(s, g) for s in scenes for g in gens]
    labels = [f"{s}\ngen {g}" for s, g in groups]
    measures = (("overfetch_inner", "inner nodes"), ("overfetch_leaves_listed", "leaves fetched"),
                ("overfetch_leaves_visited", "leaves looked at"), ("overfetch_tri_tests", "triangle tests"))
    ax = axes[0][0]
    width = 0.8 / len(measures)
    for n, (key, label) in enumerate(measures):
        vals = []
        for s, g in groups:
            r = next((idx[(s, gpu, "breadth_first", g)] for gpu in gpus
                      if _ok(idx.get((s, gpu, "breadth_first", g), {}))), None)
            vals.append(r["metrics"]["breadth_first"]["overfetch"].get(key, np.nan) if r else np.nan)
        ax.bar(np.arange(len(groups)) + (n - (len(measures) - 1) / 2) * width, vals, width, label=label,
               color=PALETTE[n])
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(groups)), labels)
    ax.set_ylabel("breadth-first / depth-first, per ray")
    ax.set_title("Over-fetching")
    ax.legend(frameon=False, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=4)
    ax = axes[0][1]
    gpu = gpus[-1]
    others = [k for k in kernels if k != "speculative_1"]
    width = 0.8 / max(1, len(others))
    for n, k in enumerate(others):
        vals = []
        hatch = []
        for s, g in groups:
            r, base = idx.get((s, gpu, k, g)), idx.get((s, gpu, "speculative_1", g))
            ok = r is not None and base is not None and _ok(r) and _ok(base)
            if ok and _sampled(r):
                vals.append(_insts_per_ray(base) / _insts_per_ray(r))
            else:
                vals.append(r["metrics"]["mrays_per_s"] / base["metrics"]["mrays_per_s"] if ok else np.nan)
            hatch.append(ok and _sampled(r))
        bars = ax.bar(np.arange(len(groups)) + (n - (len(others) - 1) / 2) * width, vals, width, label=k,
                      color=KERNEL_COLORS.get(k))
        for bar, h in zip(bars, hatch):
            if h:
                bar.set_hatch("///")
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(groups)), labels)
    ax.set_ylabel("Mrays/s / speculative while-while")
    ax.set_title(f"Performance on {gpu} (hatched: work ratio of a packet sample)")
    ax.legend(frameon=False, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    fig.suptitle(f"Breadth-first packet tracing vs depth-first, {_size_words(size)}")
    return _save(fig, path)


PLOTTERS = {"exp1": plot_exp1, "exp2": plot_exp2, "exp3": plot_exp3, "exp4": plot_exp4, "exp5": plot_exp5,
            "exp6": plot_exp6, "exp7": plot_exp7}


def main(results="results", names=None) -> list[Path]:
    """Plot every experiment that has records (or those in `names`), then write summary.md
    from all tables present. Returns the files written."""
    results = Path(results)
    written = []
    for name in names or PLOTTERS:
        text = PLOTTERS[name](results)
        if text is None:
            continue
        path = results / name / "table.md"
        path.write_text(text)
        written.append(path)
    written.append(write_summary(results))
    return written


def write_summary(results: Path) -> Path:
    parts = ["# simt-sim: reproduced experiments", "",
             f"Generated by `experiments/plots.py` from the JSON records under `{results.name}/` on "
             f"{time.strftime('%Y-%m-%d')}. See docs/experiments.md for what each experiment measures and how "
             f"it compares with the study.", ""]
    for name in PLOTTERS:
        t = results / name / "table.md"
        if not t.exists():
            continue
        text = t.read_text()
        # demote headings by one level and point images at the experiment folder
        lines = []
        for line in text.splitlines():
            if line.startswith("#"):
                line = "#" + line
            line = _relink(line, name)
            lines.append(line)
        parts += lines + [""]
    path = results / "summary.md"
    path.write_text("\n".join(parts))
    return path


def _relink(line: str, folder: str) -> str:
    import re

    return re.sub(r"\]\(([^)/]+\.png)\)", lambda m: f"]({folder}/{m.group(1)})", line)


if __name__ == "__main__":
    for p in main(sys.argv[1] if len(sys.argv) > 1 else "results"):
        print(p)
