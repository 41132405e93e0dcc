"""Generated parts of the documentation, so that the docs cannot drift from the code.

Each generated block sits between marker comments in a page under docs/:

    docs/isa.md      <!-- opcode-table:begin --> ... <!-- opcode-table:end -->   isa.markdown_table()
    docs/isa.md      <!-- isa-example:begin -->  ... <!-- isa-example:end -->    EXAMPLE_SOURCE and its
                                                                                disassembly (run here)
    docs/presets.md  <!-- presets:begin -->      ... <!-- presets:end -->        every GPUConfig field of
                                                                                every preset + derived values

    python -m simt_sim.docgen            rewrite the blocks in place
    python -m simt_sim.docgen --check    exit 1 (and name the blocks) if a committed block is stale

tests/test_110_docs.py runs the check.
"""
from __future__ import annotations

import dataclasses
import os
import sys

from . import isa
from .config import PRESETS, GPUConfig

DOCS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs")

# ---- the GPUConfig fields: unit / clock domain and meaning (presets table) -------------------------
FIELD_DOCS: dict[str, tuple[str, str]] = {
    "n_sm": ("", "streaming multiprocessors"),
    "max_warps_per_sm": ("warps", "resident warp slots per SM"),
    "max_blocks_per_sm": ("blocks", "resident blocks per SM"),
    "max_threads_per_block": ("threads", "largest block a launch may use"),
    "n_schedulers": ("", "warp schedulers per SM; warp slot w belongs to scheduler w % n_schedulers"),
    "policy": ("", "warp selection: lrr, gto or two_level"),
    "two_level_active": ("warps", "active-set size per scheduler (two_level only)"),
    "dual_issue": ("", "a second independent instruction of the same warp may issue in the same cycle"),
    "alu_lanes_per_scheduler": ("lanes", "ALU width per scheduler; initiation interval 32 / lanes"),
    "sfu_lanes_per_scheduler": ("lanes", "SFU width per scheduler (frcp, fsqrt, frsq)"),
    "ldst_lanes_per_scheduler": ("lanes", "LD/ST width per scheduler; interval 32 / lanes per memory instruction"),
    "branch_ii": ("core cycles", "initiation interval of the control unit"),
    "issue_interval": ("core cycles", "cycles between two issue slots of one scheduler (2 on Fermi: the cycles are shader clocks, a scheduler issues once per core clock); replays cost this many cycles each"),
    "registers_per_sm": ("registers", "32-bit registers per SM"),
    "max_registers_per_thread": ("registers", "launch fails above this (no spilling is modelled)"),
    "register_alloc_unit": ("registers", "registers per warp are rounded up to a multiple of this"),
    "shared_per_sm": ("bytes", "shared memory per SM (occupancy)"),
    "shared_alloc_unit": ("bytes", "shared memory per block is rounded up to this"),
    "simt_stack_depth": ("entries", "IPDOM stack entries per warp (overflow is an error)"),
    "alu_latency": ("core cycles", "dependent-issue latency of ALU ops (latency class alu)"),
    "mul_latency": ("core cycles", "imul / imad (latency class mul)"),
    "sfu_latency": ("core cycles", "frcp / fsqrt / frsq"),
    "branch_latency": ("core cycles", "a warp's next issue after any control instruction"),
    "branch_issue_delay": ("core cycles", "a guarded `bra` issues at least this long after its warp's previous instruction (nvcc's control codes before sm_90 branches); 0: off"),
    "taken_branch_latency": ("core cycles", "a warp's next issue after a `bra` that all its active lanes take; 0: `branch_latency`"),
    "divergent_branch_latency": ("core cycles", "a warp's next issue after a `bra` that splits it; 0: `branch_latency`"),
    "warpsync_latency": ("core cycles", "a warp's next issue after a `warpsync` (latency class sync; its mask has always converged under the IPDOM stack)"),
    "const_latency": ("core cycles", "`ldparam` (latency class const: a kernel parameter from the constant bank); 0: `alu_latency`"),
    "barrier_latency": ("core cycles", "a warp's next issue is at least this long after it arrives at a barrier and after the release"),
    "shared_latency": ("core cycles", "shared-memory load latency without conflicts"),
    "shared_atomic_cycles": ("core cycles", "per serialized shared atomic step"),
    "shared_banks": ("banks", "4-byte shared-memory banks"),
    "core_mhz": ("MHz", "core (shader) clock"),
    "l2_mhz": ("MHz", "L2 clock; '= core' means the L2 runs on the core clock"),
    "dram_mhz": ("MHz", "DRAM command clock (bandwidth below is per such clock)"),
    "l1_bytes": ("bytes", "L1 data cache per SM"),
    "l1_line": ("bytes", "L1 line"),
    "l1_ways": ("ways", "L1 associativity"),
    "l1_hit_latency": ("core cycles", "L1 hit (load-to-use)"),
    "l1_caches_global": ("", "global loads are cached in L1 (else they go to L2 in sectors)"),
    "l1_caches_local": ("", "local loads/stores are cached in L1 (write-back)"),
    "ro_enabled": ("", "ld.ro uses the read-only (texture) cache"),
    "ro_via_l1": ("", "the read-only path is the L1 itself (unified L1/texture)"),
    "ro_bytes": ("bytes", "read-only cache per SM (unused when ro_via_l1)"),
    "ro_line": ("bytes", "read-only cache line (unused when ro_via_l1)"),
    "ro_ways": ("ways", "read-only cache associativity (unused when ro_via_l1)"),
    "ro_hit_latency": ("core cycles", "read-only cache hit (unused when ro_via_l1)"),
    "mshrs_per_sm": ("entries", "outstanding L1/RO/uncached load misses per SM; a global/local/read-only load issues only while one is free"),
    "l1_tag_line_bytes": ("bytes", "the line one L1 tag lookup covers (Volta and later tag 128-B lines)"),
    "l1_tag_cycles_per_line": ("SM cycles", "the SM's one L1 tag stage, shared by its schedulers, spends this per distinct tag line of a global/local/read-only load or store (0: no tag stage)"),
    "l1_tag_line_spacing": ("core cycles", "with a tag stage: cycles between one request's successive lines reaching the cache (the extra latency of a divergent request)"),
    "l1_load_cycles_per_word": ("SM cycles", "the L1 data stage (with the tag stage): a load holds the SM's stage this long per 32-bit word per lane (4-/8-/16-B: 1/2/4 cycles, whatever the active lanes; 0: not modelled)"),
    "l1_vector_load_latency": ("core cycles", "with the data stage: the extra latency of an 8- or 16-B load over a 4-B one"),
    "l1_load_group_latency": ("core cycles", "with the data stage: the extra latency per further group of 128 B / width lanes with an active lane (quarter-warps for 16 B, half-warps for 8 B)"),
    "l1_bank_conflicts": ("", "with the tag stage (one stage): a request's cost is set by the L1's 32 data banks, max(T(lines), bank wavefronts, words), where lines whose words lie in different banks share a cycle; False: a cycle per distinct line"),
    "l1_tag_small_lines_per_cycle": ("lines / SM cycle", "with bank conflicts: T(k) = min(k / this, l1_tag_request_cycles + k / l1_tag_lines_per_cycle), the tag lookups of a request's k lines"),
    "l1_tag_lines_per_cycle": ("lines / SM cycle", "with bank conflicts: the tag lookups' rate beyond a request's first cycle (T(k) above; also the k-th line's earliest start, k / this)"),
    "l1_tag_request_cycles": ("SM cycles", "with bank conflicts: the request's own cycle in T(k)"),
    "l1_sched_load_latency": ("core cycles", "with the tag stage: a load arrives this much later per load of its own scheduler in flight beyond the first l1_sched_load_free (0: not modelled)"),
    "l1_sched_load_free": ("loads", "with l1_sched_load_latency: the scheduler's loads in flight that cost nothing"),
    "l1_sched_load_max": ("core cycles", "with l1_sched_load_latency: the most a load is delayed so"),
    "l1_data_stage_pipelined": ("", "with the data stage: True, it is a stage of its own beside the tag stage, joined when the request's tag lookups start (one request's tag lookups overlap another's data; a load's wait for earlier data delays it); False, one stage held max(tag lines, words) per load"),
    "replays": ("", "each L1-line-sized block a memory instruction touches beyond the first costs an issue slot"),
    "sector_bytes": ("bytes", "sector size (uncached accesses, sector counts)"),
    "l2_bytes": ("bytes", "L2 size (all banks)"),
    "l2_line": ("bytes", "L2 line = DRAM request (32: the L2 works in sectors)"),
    "l2_ways": ("ways", "L2 associativity"),
    "l2_banks": ("banks", "L2 banks (slices); line -> bank = line % banks"),
    "l2_hit_latency": ("L2 clocks", "L2 hit, full round trip from the SM"),
    "l2_bank_bytes_per_cycle": ("B / L2 clock", "bank bandwidth; a line access holds its bank max(bytes moved, 32) / this"),
    "l2_atomic_cycles": ("L2 clocks", "per serialized same-address global atomic"),
    "dram_channels": ("channels", "DRAM channels; channel = (addr // interleave) % channels"),
    "dram_bytes_per_cycle": ("B / DRAM clock", "all channels together"),
    "dram_latency": ("DRAM clocks", "added to the L2 latency on a miss"),
    "dram_interleave": ("bytes", "channel interleaving granularity"),
    "max_cycles": ("core cycles", "watchdog: stop the launch beyond this"),
    "no_progress_cycles": ("core cycles", "watchdog: stop if nothing issued for this long"),
}

# ---- the example kernel of docs/isa.md (run by generate()) ---------------------------------------
EXAMPLE_SOURCE = '''\
from simt_sim.builder import KernelBuilder

b = KernelBuilder("sum_until_negative")
src, out, n = b.param("src"), b.param("out"), b.param("n")
tid = b.global_thread_id()
acc = b.mov(0.0)
i = b.mov(0)
with b.region("loop"):
    with b.while_(lambda: b.isetp("lt", i, n)):
        with b.scope():                              # registers allocated here are recycled
            v = b.ld("global", b.imad(b.iadd(tid, i), 4, src))
            b.break_(guard=b.fsetp("lt", v, 0.0))    # lanes that read a negative value leave
            b.fadd(acc, v, out=acc)
            b.iadd(i, 1, out=i)
b.st("global", b.imad(tid, 4, out), acc)
prog = b.build()
print(prog.disassemble())
'''


def _example_block() -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(EXAMPLE_SOURCE, "<docgen example>", "exec"), {"__name__": "__docgen__"})
    return ("```python\n" + EXAMPLE_SOURCE + "```\n\nOutput (generated by `python -m simt_sim.docgen`):\n\n```\n"
            + buf.getvalue().rstrip("\n") + "\n```")


# ---- presets table ---------------------------------------------------------------------------------
def _fmt(field: str, v) -> str:
    if v is None:
        return "= core" if field == "l2_mhz" else "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, int):
        if (field.endswith("_bytes") and field not in ("dram_bytes_per_cycle",)) or field == "shared_per_sm":
            if v >= 1 << 20 and v % (1 << 20) == 0:
                return f"{v >> 20} MiB"
            if v >= 1 << 10 and v % (1 << 10) == 0:
                return f"{v >> 10} KiB"
        return f"{v:,}" if v >= 100_000 else str(v)
    return str(v)


def presets_table() -> str:
    names = list(PRESETS)
    cfgs = [PRESETS[n] for n in names]
    lines = ["| field | unit | " + " | ".join(names) + " | meaning |",
             "|---|---|" + "---:|" * len(names) + "---|"]
    for f in dataclasses.fields(GPUConfig):
        if f.name == "name":
            continue
        unit, meaning = FIELD_DOCS.get(f.name, ("", ""))
        vals = [_fmt(f.name, getattr(c, f.name)) for c in cfgs]
        lines.append(f"| `{f.name}` | {unit} | " + " | ".join(vals) + f" | {meaning} |")
    # derived values, as the engine sees them (core cycles)
    der = [c.derived() for c in cfgs]
    rows = [
        ("peak DRAM bandwidth", "GB/s", [f"{d['peak_dram_gbps']:.1f}" for d in der]),
        ("peak DRAM bytes per core cycle", "B", [f"{d['peak_dram_bytes_per_core_cycle']:.2f}" for d in der]),
        ("L2 hit latency", "core cycles", [f"{d['l2_hit']:.1f}" for d in der]),
        ("DRAM latency beyond L2", "core cycles", [f"{d['dram_latency']:.1f}" for d in der]),
        ("L2 bank occupancy per 32-B sector", "core cycles", [f"{32 * d['l2_cycles_per_byte']:.2f}" for d in der]),
        ("L2 atomic step", "core cycles", [f"{d['l2_atomic']:.2f}" for d in der]),
        ("ALU / SFU / LDST initiation interval", "core cycles",
         [f"{32 / c.alu_lanes_per_scheduler:.3g} / {32 / c.sfu_lanes_per_scheduler:.3g} / "
          f"{32 / c.ldst_lanes_per_scheduler:.3g}" for c in cfgs]),
        ("L1 sets", "", [str(c.l1_bytes // (c.l1_line * c.l1_ways)) for c in cfgs]),
        ("read-only cache sets", "", ["(L1)" if c.ro_via_l1 else str(c.ro_bytes // (c.ro_line * c.ro_ways))
                                      for c in cfgs]),
        ("L2 sets per bank", "", [str(c.l2_bytes // (c.l2_line * c.l2_ways * c.l2_banks)) for c in cfgs]),
        ("cores per SM (ALU lanes x schedulers)", "", [f"{c.alu_lanes_per_scheduler * c.n_schedulers:g}"
                                                       for c in cfgs]),
    ]
    lines += ["", "Derived (what the engine uses, from `GPUConfig.derived()` and the fields above):", "",
              "| quantity | unit | " + " | ".join(names) + " |", "|---|---|" + "---:|" * len(names)]
    for label, unit, vals in rows:
        lines.append(f"| {label} | {unit} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


# ---- marker plumbing -----------------------------------------------------------------------------------
BLOCKS = (
    # (page, marker, generator)
    ("isa.md", "opcode-table", isa.markdown_table),
    ("isa.md", "isa-example", _example_block),
    ("presets.md", "presets", presets_table),
)


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def extract(text: str, name: str) -> str:
    """The content between the markers (without the newlines next to them)."""
    begin, end = markers(name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < 0 or j < i:
        raise ValueError(f"markers {begin} ... {end} not found")
    return text[i + len(begin):j].strip("\n")


def replace(text: str, name: str, content: str) -> str:
    begin, end = markers(name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < 0 or j < i:
        raise ValueError(f"markers {begin} ... {end} not found")
    return text[:i + len(begin)] + "\n" + content.strip("\n") + "\n" + text[j:]


def stale(docs_dir: str = DOCS_DIR) -> list[str]:
    """Blocks whose committed content differs from the generated one ('page:marker')."""
    out = []
    for page, name, gen in BLOCKS:
        with open(os.path.join(docs_dir, page)) as f:
            text = f.read()
        if extract(text, name) != gen().strip("\n"):
            out.append(f"{page}:{name}")
    return out


def generate(docs_dir: str = DOCS_DIR) -> list[str]:
    """Rewrite every generated block in place; returns the pages changed."""
    changed = []
    for page in sorted({p for p, _, _ in BLOCKS}):
        path = os.path.join(docs_dir, page)
        with open(path) as f:
            text = f.read()
        new = text
        for p, name, gen in BLOCKS:
            if p == page:
                new = replace(new, name, gen())
        if new != text:
            with open(path, "w") as f:
                f.write(new)
            changed.append(page)
    return changed


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--check" in argv:
        bad = stale()
        if bad:
            print("stale generated docs: " + ", ".join(bad) + " (run python -m simt_sim.docgen)")
            return 1
        print("generated docs are up to date")
        return 0
    changed = generate()
    print("updated: " + (", ".join(changed) if changed else "nothing (already up to date)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
