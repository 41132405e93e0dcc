"""The SASS control codes of the timed CUDA kernels (issue 12): what nvcc told the H100's schedulers.

Every sm_90 instruction is 16 bytes; the high 64-bit word's top bits are its control code (as
decoded by the open Volta-and-later SASS assemblers): bits 41-44 the stall count (cycles before the
warp's next instruction may issue), 45 the yield flag, 46-48 the barrier the instruction's result
sets when it completes (7: none), 49-51 the barrier it sets when its operands are read (7: none),
52-57 the barriers it waits for, 58-61 the operand-reuse flags. `cuobjdump -sass` prints the
instructions without these, so the committed listing (`results/h100/gpu_kernels_sass.txt.gz`)
cannot show them; this script reads them from the cubin the device machine built
(`gpu_timing_correlation.py pack`: gpu_kernels.cubin) and commits them as JSON beside the listing.

    python3 experiments/sass_control.py decode .gw/gpu_kernels.cubin results/h100/sass_control.json.gz
    python3 experiments/sass_control.py summary results/h100/sass_control.json.gz

The simulator times dependent instructions by its per-unit latencies (alu_latency, mul_latency ...,
docs/engine.md); `summary` lists, per mnemonic, the stall counts nvcc gave an instruction whose next
instruction reads its destination register, the figure to compare those latencies with.
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import re
import struct
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SASS = ROOT / "results" / "h100" / "gpu_kernels_sass.txt.gz"


def elf_sections(data: bytes) -> dict:
    """{section name: (file offset, size)} of a 64-bit little-endian ELF file (a cubin)."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a 64-bit little-endian ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    heads = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    str_off, str_size = heads[shstrndx][4], heads[shstrndx][5]
    names = data[str_off:str_off + str_size]
    out = {}
    for h in heads:
        end = names.index(b"\0", h[0])
        out[names[h[0]:end].decode()] = (h[4], h[5])
    return out


def control(hi: int) -> dict:
    """The control code in an instruction's high 64-bit word."""
    c = hi >> 41
    return {"stall": c & 0xF, "yield": (c >> 4) & 1, "write_barrier": (c >> 5) & 7, "read_barrier": (c >> 8) & 7,
            "wait_mask": (c >> 11) & 0x3F, "reuse": (c >> 17) & 0xF}


def sass_listing(text: str) -> dict:
    """{kernel: {address: instruction text}} from `cuobjdump -sass` output."""
    out = {}
    for block in text.split("Function : ")[1:]:
        name = block.split("\n", 1)[0].strip()
        out[name] = {int(a, 16): s.strip() for a, s in re.findall(r"/\*([0-9a-f]{4,})\*/\s+(.*?)\s*;", block)}
    return out


def decode(cubin: str, out_path: str) -> dict:
    data = Path(cubin).read_bytes()
    listing = sass_listing(gzip.open(SASS, "rt").read())
    res = {"cubin_bytes": len(data), "kernels": {}}
    for name, (off, size) in sorted(elf_sections(data).items()):
        if not name.startswith(".text."):
            continue
        kernel = name[len(".text."):]
        text = listing.get(kernel, {})
        rows = []
        for k in range(size // 16):
            _, hi = struct.unpack_from("<QQ", data, off + 16 * k)
            if 16 * k in text:  # the listing stops at the kernel's last real instruction (no padding NOPs)
                rows.append({"addr": 16 * k, "sass": text[16 * k], **control(hi)})
        res["kernels"][kernel] = rows
    tmp = out_path + ".tmp"
    raw = json.dumps(res, separators=(",", ":")).encode()
    Path(tmp).write_bytes(gzip.compress(raw, mtime=0) if out_path.endswith(".gz") else raw)
    os.replace(tmp, out_path)
    return res


def load(path: str) -> dict:
    raw = Path(path).read_bytes()
    return json.loads(gzip.decompress(raw) if path.endswith(".gz") else raw)


_REG = re.compile(r"\bR(\d+)\b")


def _dest_and_sources(sass: str):
    """(destination register or None, set of source registers) of a plain instruction's text."""
    body = re.sub(r"^@!?U?P\w+\s+", "", sass)
    mnemonic, _, ops = body.partition(" ")
    parts = [p.strip() for p in ops.split(",")]
    if not parts or not parts[0]:
        return mnemonic, None, set()
    regs0 = _REG.findall(parts[0])
    # stores, branches and compares write no register first
    writes = not mnemonic.startswith(("ST", "BRA", "BSSY", "BSYNC", "EXIT", "CALL", "RET", "ISETP", "FSETP", "BAR"))
    dest = int(regs0[0]) if writes and regs0 and parts[0].startswith("R") else None
    srcs = {int(r) for p in (parts[1:] if dest is not None else parts) for r in _REG.findall(p)}
    return mnemonic, dest, srcs


def dependent_stalls(res: dict, kernels=None) -> dict:
    """{mnemonic: Counter(stall count)} over the instructions whose next instruction reads their
    destination register (fixed-latency results only: no wait on a barrier set by a load)."""
    out = defaultdict(Counter)
    for kernel, rows in res["kernels"].items():
        if kernels is not None and kernel not in kernels:
            continue
        for a, b in zip(rows, rows[1:]):
            m, dest, _ = _dest_and_sources(a["sass"])
            _, _, srcs = _dest_and_sources(b["sass"])
            if dest is not None and dest in srcs and a["write_barrier"] == 7:
                out[m][a["stall"]] += 1
    return out


def summary(path: str) -> str:
    res = load(path)
    lines = ["| mnemonic | instructions whose next one reads their result | stall counts (count) |", "|---|---:|---|"]
    dep = dependent_stalls(res)
    for m, c in sorted(dep.items(), key=lambda kv: -sum(kv[1].values())):
        if sum(c.values()) >= 5:
            lines.append(f"| {m} | {sum(c.values())} | " + ", ".join(f"{s} ({n})" for s, n in sorted(c.items())) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("decode")
    p.add_argument("cubin")
    p.add_argument("out")
    p = sub.add_parser("summary")
    p.add_argument("results")
    a = ap.parse_args(argv)
    if a.cmd == "decode":
        r = decode(a.cubin, a.out)
        print(f"{len(r['kernels'])} kernels, {sum(len(v) for v in r['kernels'].values())} instructions")
    else:
        print(summary(a.results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
