"""The instruction set: ONE table of opcodes drives the encoder, decoder, disassembler and the
opcode table in docs/isa.md.

Encoding: a program is an int32 array of shape (n_instructions, N_FIELDS). Every instruction
uses the same fields; which ones are meaningful is given by the row's operand kinds.

Registers are 32-bit and untyped (the engine keeps a uint32 register file with a float32 view
of the same storage). Predicates are 1 bit per lane (the engine keeps a 32-bit lane mask per
predicate register). Every instruction may carry a guard predicate (`@p` / `@!p`): lanes whose
guard is false do nothing.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

# ---- instruction fields -------------------------------------------------------------------
F_OP, F_D, F_A, F_B, F_C, F_IMM, F_GUARD, F_GNEG, F_TARGET, F_RECONV, F_REGION, F_FLAGS, F_MOD = range(13)
N_FIELDS = 13
FLAG_B_IMM = 1  # operand b is the immediate in F_IMM instead of a register

# ---- units and latency classes (indices into GPUConfig arrays) ---------------------------
UNIT_ALU, UNIT_SFU, UNIT_LDST, UNIT_CTRL = range(4)
UNIT_NAMES = ("alu", "sfu", "ldst", "ctrl")
LAT_ALU, LAT_MUL, LAT_SFU, LAT_CTRL, LAT_MEM, LAT_CONST, LAT_SYNC = range(7)
LAT_NAMES = ("alu", "mul", "sfu", "ctrl", "mem", "const", "sync")

# ---- memory modifiers (packed into F_MOD) --------------------------------------------------
SPACE_GLOBAL, SPACE_LOCAL, SPACE_SHARED, SPACE_RO = range(4)
SPACE_NAMES = ("global", "local", "shared", "ro")
ATOM_ADD, ATOM_INC, ATOM_MIN, ATOM_MAX, ATOM_EXCH, ATOM_CAS = range(6)
ATOM_NAMES = ("add", "inc", "min", "max", "exch", "cas")
CMP_EQ, CMP_NE, CMP_LT, CMP_LE, CMP_GT, CMP_GE = range(6)
CMP_NAMES = ("eq", "ne", "lt", "le", "gt", "ge")


def mem_mod(space: int, width: int, atom: int = 0) -> int:
    """Pack memory space, access width in 32-bit words (1, 2, 4) and atomic op into F_MOD."""
    return space | (width << 4) | (atom << 8)


def mod_space(mod: int) -> int:
    return mod & 15


def mod_width(mod: int) -> int:
    return (mod >> 4) & 15


def mod_atom(mod: int) -> int:
    return (mod >> 8) & 15


# ---- special registers ----------------------------------------------------------------------
SR_LANEID, SR_WARPID, SR_TID, SR_NTID, SR_CTAID, SR_NCTAID, SR_LANEMASK_LT, SR_SMID, SR_CLOCK, SR_GTID = range(10)
SREG_NAMES = ("laneid", "warpid", "tid", "ntid", "ctaid", "nctaid", "lanemask_lt", "smid", "clock", "gtid")

# ---- operand kinds ----------------------------------------------------------------------------
# d: destination register (width = row width), a/b/c: source registers,
# b?: register or immediate, i: immediate, pd: destination predicate, pa/pb/pc: source predicates
# (stored in F_A/F_B/F_C), t: branch target, sr: special register id (in F_IMM),
# [a]: address register a plus byte offset F_IMM, s: stored value registers starting at b.
OPERAND_FIELD = {"d": F_D, "a": F_A, "b": F_B, "b?": F_B, "c": F_C, "pd": F_D, "pa": F_A,
                 "pb": F_B, "pc": F_C, "i": F_IMM, "t": F_TARGET, "sr": F_IMM, "[a]": F_A, "s": F_B}


@dataclass(frozen=True)
class Op:
    code: int
    name: str
    operands: tuple[str, ...]
    unit: int
    latency: int
    float_imm: bool = False  # immediates of this op are float32 bits
    mod: int = 0  # fixed F_MOD for memory rows; -1 means "the builder supplies it" (compares)
    doc: str = ""

    @property
    def width(self) -> int:
        """Registers written by d (or read by s) for vector memory ops; 1 otherwise."""
        return mod_width(self.mod) if self.unit == UNIT_LDST else 1

    @property
    def is_memory(self) -> bool:
        return self.unit == UNIT_LDST


A, S, M, C = UNIT_ALU, UNIT_SFU, UNIT_LDST, UNIT_CTRL


def _rows() -> list[Op]:
    rows = [
        # integer ALU
        Op(1, "mov", ("d", "b?"), A, LAT_ALU, doc="d = b"),
        Op(2, "iadd", ("d", "a", "b?"), A, LAT_ALU, doc="d = a + b (wraps)"),
        Op(3, "isub", ("d", "a", "b?"), A, LAT_ALU, doc="d = a - b (wraps)"),
        Op(4, "imul", ("d", "a", "b?"), A, LAT_MUL, doc="d = low 32 bits of a * b"),
        Op(5, "imad", ("d", "a", "b?", "c"), A, LAT_MUL, doc="d = a * b + c (low 32 bits)"),
        Op(6, "shl", ("d", "a", "b?"), A, LAT_ALU, doc="d = a << (b & 31)"),
        Op(7, "shr", ("d", "a", "b?"), A, LAT_ALU, doc="d = a >> (b & 31), logical"),
        Op(8, "sra", ("d", "a", "b?"), A, LAT_ALU, doc="d = a >> (b & 31), arithmetic"),
        Op(9, "and", ("d", "a", "b?"), A, LAT_ALU, doc="d = a & b"),
        Op(10, "or", ("d", "a", "b?"), A, LAT_ALU, doc="d = a | b"),
        Op(11, "xor", ("d", "a", "b?"), A, LAT_ALU, doc="d = a ^ b"),
        Op(12, "not", ("d", "a"), A, LAT_ALU, doc="d = ~a"),
        Op(13, "imin", ("d", "a", "b?"), A, LAT_ALU, doc="d = min(a, b), signed"),
        Op(14, "imax", ("d", "a", "b?"), A, LAT_ALU, doc="d = max(a, b), signed"),
        Op(15, "umin", ("d", "a", "b?"), A, LAT_ALU, doc="d = min(a, b), unsigned"),
        Op(16, "umax", ("d", "a", "b?"), A, LAT_ALU, doc="d = max(a, b), unsigned"),
        Op(17, "imin3", ("d", "a", "b?", "c"), A, LAT_ALU, doc="d = min(a, b, c), signed"),
        Op(18, "imax3", ("d", "a", "b?", "c"), A, LAT_ALU, doc="d = max(a, b, c), signed"),
        Op(19, "vminmax", ("d", "a", "b?", "c"), A, LAT_ALU,
           doc="d = max(min(a, b), c), signed (Kepler vmin/vmax; on float bits of non-negative floats)"),
        Op(20, "vmaxmin", ("d", "a", "b?", "c"), A, LAT_ALU, doc="d = min(max(a, b), c), signed"),
        Op(21, "popc", ("d", "a"), A, LAT_ALU, doc="d = number of set bits of a"),
        Op(22, "sel", ("d", "a", "b?", "pc"), A, LAT_ALU, doc="d = pc ? a : b"),
        # float ALU
        Op(30, "fadd", ("d", "a", "b?"), A, LAT_ALU, True, doc="d = a + b (float32)"),
        Op(31, "fsub", ("d", "a", "b?"), A, LAT_ALU, True, doc="d = a - b"),
        Op(32, "fmul", ("d", "a", "b?"), A, LAT_ALU, True, doc="d = a * b"),
        Op(33, "ffma", ("d", "a", "b?", "c"), A, LAT_ALU, True, doc="d = a * b + c (exact product; sum rounded to float64, then float32)"),
        Op(34, "fmin", ("d", "a", "b?"), A, LAT_ALU, True, doc="d = fminf(a, b)"),
        Op(35, "fmax", ("d", "a", "b?"), A, LAT_ALU, True, doc="d = fmaxf(a, b)"),
        Op(36, "fabs", ("d", "a"), A, LAT_ALU, doc="d = |a|"),
        Op(37, "fneg", ("d", "a"), A, LAT_ALU, doc="d = -a"),
        Op(38, "i2f", ("d", "a"), A, LAT_ALU, doc="d = float(int32 a)"),
        Op(39, "u2f", ("d", "a"), A, LAT_ALU, doc="d = float(uint32 a)"),
        Op(40, "f2i", ("d", "a"), A, LAT_ALU, doc="d = int32(trunc(a)), saturating"),
        Op(41, "f2u", ("d", "a"), A, LAT_ALU, doc="d = uint32(trunc(a)), saturating"),
        # special function unit
        Op(50, "frcp", ("d", "a"), S, LAT_SFU, doc="d = 1 / a"),
        Op(51, "fsqrt", ("d", "a"), S, LAT_SFU, doc="d = sqrt(a)"),
        Op(52, "frsq", ("d", "a"), S, LAT_SFU, doc="d = 1 / sqrt(a)"),
        # compares and predicate logic
        Op(60, "isetp", ("pd", "a", "b?"), A, LAT_ALU, mod=-1, doc="pd = a <cmp> b, signed"),
        Op(61, "usetp", ("pd", "a", "b?"), A, LAT_ALU, mod=-1, doc="pd = a <cmp> b, unsigned"),
        Op(62, "fsetp", ("pd", "a", "b?"), A, LAT_ALU, True, mod=-1, doc="pd = a <cmp> b, float (false on NaN except ne)"),
        Op(63, "pand", ("pd", "pa", "pb"), A, LAT_ALU, doc="pd = pa & pb"),
        Op(64, "por", ("pd", "pa", "pb"), A, LAT_ALU, doc="pd = pa | pb"),
        Op(65, "pxor", ("pd", "pa", "pb"), A, LAT_ALU, doc="pd = pa ^ pb"),
        Op(66, "pnot", ("pd", "pa"), A, LAT_ALU, doc="pd = !pa"),
        Op(67, "pset", ("pd", "i"), A, LAT_ALU, doc="pd = (i != 0) on the active lanes"),
        # warp-wide operations (over active lanes only)
        Op(70, "vote.any", ("pd", "pa"), A, LAT_ALU, doc="pd = pa on any active lane"),
        Op(71, "vote.all", ("pd", "pa"), A, LAT_ALU, doc="pd = pa on all active lanes"),
        Op(72, "ballot", ("d", "pa"), A, LAT_ALU, doc="d = mask of active lanes with pa"),
        Op(73, "shfl.idx", ("d", "a", "b?"), A, LAT_ALU, doc="d = a of lane b (own a if that lane is inactive)"),
        Op(74, "shfl.up", ("d", "a", "b?"), A, LAT_ALU, doc="d = a of lane (lane - b), own a below 0"),
        Op(75, "shfl.down", ("d", "a", "b?"), A, LAT_ALU, doc="d = a of lane (lane + b), own a past 31"),
        Op(76, "shfl.xor", ("d", "a", "b?"), A, LAT_ALU, doc="d = a of lane (lane ^ b)"),
        Op(77, "s2r", ("d", "sr"), A, LAT_ALU, doc="d = special register"),
        Op(78, "ldparam", ("d", "i"), A, LAT_CONST, doc="d = kernel parameter word i (constant bank)"),
        Op(79, "warpsync", ("a",), A, LAT_SYNC, doc="sync the lanes of mask a (under the IPDOM stack the "
           "running lanes are the converged ones; a is read, a scoreboard dependency, but not compared with "
           "them): no effect on values; the warp's next instruction issues `warpsync_latency` cycles later"),
    ]
    code = 80
    for space in (SPACE_GLOBAL, SPACE_LOCAL, SPACE_SHARED, SPACE_RO):
        for width, suffix in ((1, ""), (2, ".v2"), (4, ".v4")):
            rows.append(Op(code, f"ld.{SPACE_NAMES[space]}{suffix}", ("d", "[a]"), M, LAT_MEM,
                           mod=mem_mod(space, width), doc=f"d..d+{width - 1} = {SPACE_NAMES[space]}[a + i]"))
            code += 1
    for space in (SPACE_GLOBAL, SPACE_LOCAL, SPACE_SHARED):
        for width, suffix in ((1, ""), (2, ".v2"), (4, ".v4")):
            rows.append(Op(code, f"st.{SPACE_NAMES[space]}{suffix}", ("[a]", "s"), M, LAT_MEM,
                           mod=mem_mod(space, width), doc=f"{SPACE_NAMES[space]}[a + i] = b..b+{width - 1}"))
            code += 1
    for space in (SPACE_GLOBAL, SPACE_SHARED):
        for atom in range(6):
            ops = ("d", "[a]", "b", "c") if atom == ATOM_CAS else ("d", "[a]", "b")
            rows.append(Op(code, f"atom.{SPACE_NAMES[space]}.{ATOM_NAMES[atom]}", ops, M, LAT_MEM,
                           mod=mem_mod(space, 1, atom),
                           doc="d = old value; " + ("[a+i] = (old == b) ? c : old" if atom == ATOM_CAS
                                                    else f"[a+i] = {ATOM_NAMES[atom]}(old, b)")))
            code += 1
    assert code <= 120
    rows += [
        Op(120, "bra", ("t",), C, LAT_CTRL, doc="branch to t for lanes whose guard holds; F_RECONV is the reconvergence pc"),
        Op(121, "ssy", ("t",), C, LAT_CTRL, doc="set synchronization point t: the warp reconverges there"),
        Op(122, "brk", ("t",), C, LAT_CTRL, doc="break: guarded lanes leave the loop whose ssy point is t"),
        Op(123, "cont", ("t",), C, LAT_CTRL, doc="continue: guarded lanes wait at the loop's continue point t"),
        Op(124, "exit", (), C, LAT_CTRL, doc="guarded lanes terminate"),
        Op(125, "bar", (), C, LAT_CTRL, doc="block-wide barrier (counts warps, as Fermi/Kepler do)"),
        Op(126, "nop", (), A, LAT_ALU, doc="no operation"),
    ]
    return rows


OPS: tuple[Op, ...] = tuple(_rows())
BY_NAME: dict[str, Op] = {op.name: op for op in OPS}
BY_CODE: dict[int, Op] = {op.code: op for op in OPS}
assert len(BY_NAME) == len(OPS) and len(BY_CODE) == len(OPS)
MAX_OPCODE = 127

# Opcode constants for the engine (compile-time constants for numba), generated from the table:
# OP_<NAME> with dots as underscores (ld.global.v4 -> OP_LD_GLOBAL_V4). Codes are fixed: never
# renumber a row, append instead.
def const_name(name: str) -> str:
    return "OP_" + name.upper().replace(".", "_")


for _op in OPS:
    globals()[const_name(_op.name)] = _op.code
OP_LD_FIRST = min(op.code for op in OPS if op.name.startswith("ld."))
OP_ST_FIRST = min(op.code for op in OPS if op.name.startswith("st."))
OP_ATOM_FIRST = min(op.code for op in OPS if op.name.startswith("atom."))
OP_MEM_END = max(op.code for op in OPS if op.unit == UNIT_LDST) + 1
assert OP_LD_FIRST < OP_ST_FIRST < OP_ATOM_FIRST < OP_MEM_END
assert all((op.unit == UNIT_LDST) == (OP_LD_FIRST <= op.code < OP_MEM_END) for op in OPS)

# Each opcode's kind picks the engine's execution unit function; codes without a row are
# KIND_INVALID, and the engine stops with an error on them.
KIND_INVALID, KIND_ALU, KIND_PRED, KIND_WARP, KIND_MEM, KIND_CTRL = -1, 0, 1, 2, 3, 4
KIND_NAMES = ("alu", "predicate", "warp", "memory", "control")
_PRED_OPS = {"isetp", "usetp", "fsetp", "pand", "por", "pxor", "pnot", "pset"}
_WARP_OPS = {"vote.any", "vote.all", "ballot", "shfl.idx", "shfl.up", "shfl.down", "shfl.xor", "s2r", "ldparam",
             "warpsync"}


def op_kind(op: Op) -> int:
    if op.unit == UNIT_LDST:
        return KIND_MEM
    if op.unit == UNIT_CTRL:
        return KIND_CTRL
    if op.name in _PRED_OPS:
        return KIND_PRED
    if op.name in _WARP_OPS:
        return KIND_WARP
    return KIND_ALU  # integer, float, conversion, special-function and nop


KIND_BY_CODE = [KIND_INVALID] * (MAX_OPCODE + 1)
for _op in OPS:
    KIND_BY_CODE[_op.code] = op_kind(_op)


# ---- encoder / decoder ---------------------------------------------------------------------------
def f32_bits(x: float) -> int:
    """float -> int32 bit pattern (as stored in F_IMM)."""
    return struct.unpack("<i", struct.pack("<f", float(x)))[0]


def bits_f32(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(i)))[0]


def to_i32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - (1 << 32) if x >= (1 << 31) else x


@dataclass
class Instr:
    """One decoded instruction; the builder creates these, `encode` turns them into rows."""
    op: str
    d: int = 0
    a: int = 0
    b: int = 0
    c: int = 0
    imm: int = 0
    b_imm: bool = False
    guard: int = -1
    guard_neg: bool = False
    target: int = -1
    reconv: int = -1
    region: int = 0
    mod: int = 0


def encode(instr: Instr) -> list[int]:
    op = BY_NAME.get(instr.op)
    if op is None:
        raise ValueError(f"unknown opcode {instr.op!r}")
    row = [0] * N_FIELDS
    row[F_OP] = op.code
    row[F_D], row[F_A], row[F_B], row[F_C] = instr.d, instr.a, instr.b, instr.c
    row[F_IMM] = to_i32(instr.imm)
    row[F_GUARD] = instr.guard
    row[F_GNEG] = int(instr.guard_neg)
    row[F_TARGET], row[F_RECONV] = instr.target, instr.reconv
    row[F_REGION] = instr.region
    row[F_FLAGS] = FLAG_B_IMM if instr.b_imm else 0
    row[F_MOD] = instr.mod if op.mod == -1 else op.mod
    return row


def decode(row) -> Instr:
    op = BY_CODE.get(int(row[F_OP]))
    if op is None:
        raise ValueError(f"unknown opcode number {int(row[F_OP])}")
    return Instr(op=op.name, d=int(row[F_D]), a=int(row[F_A]), b=int(row[F_B]), c=int(row[F_C]),
                 imm=int(row[F_IMM]), b_imm=bool(int(row[F_FLAGS]) & FLAG_B_IMM), guard=int(row[F_GUARD]),
                 guard_neg=bool(row[F_GNEG]), target=int(row[F_TARGET]), reconv=int(row[F_RECONV]),
                 region=int(row[F_REGION]), mod=int(row[F_MOD]))


def disassemble_one(instr: Instr) -> str:
    op = BY_NAME[instr.op]
    name = op.name + (f".{CMP_NAMES[instr.mod]}" if op.mod == -1 else "")
    parts = []
    for kind in op.operands:
        if kind == "d":
            parts.append(f"r{instr.d}" if op.width == 1 else f"r{instr.d}:{op.width}")
        elif kind in ("a", "c"):
            parts.append(f"r{getattr(instr, kind)}")
        elif kind == "b":
            parts.append(f"r{instr.b}")
        elif kind == "b?":
            if instr.b_imm:
                parts.append(repr(bits_f32(instr.imm)) if op.float_imm else str(instr.imm))
            else:
                parts.append(f"r{instr.b}")
        elif kind in ("pd", "pa", "pb", "pc"):
            parts.append(f"p{getattr(instr, {'pd': 'd', 'pa': 'a', 'pb': 'b', 'pc': 'c'}[kind])}")
        elif kind == "i":
            parts.append(str(instr.imm))
        elif kind == "sr":
            parts.append(f"%{SREG_NAMES[instr.imm]}")
        elif kind == "[a]":
            parts.append(f"[r{instr.a}{instr.imm:+d}]")
        elif kind == "s":
            parts.append(f"r{instr.b}" if op.width == 1 else f"r{instr.b}:{op.width}")
        elif kind == "t":
            parts.append(f"@{instr.target}")
    text = name + (" " + ", ".join(parts) if parts else "")
    if op.name == "bra":
        text += f" (reconv @{instr.reconv})"
    if instr.guard >= 0:
        text = f"@{'!' if instr.guard_neg else ''}p{instr.guard} " + text
    return text


def registers_read(instr: Instr) -> list[int]:
    """General registers an instruction reads (the scoreboard waits on these)."""
    op = BY_NAME[instr.op]
    regs = []
    for kind in op.operands:
        if kind in ("a", "c", "b", "[a]"):
            regs.append(getattr(instr, "a" if kind == "[a]" else kind))
        elif kind == "b?" and not instr.b_imm:
            regs.append(instr.b)
        elif kind == "s":
            regs.extend(range(instr.b, instr.b + op.width))
    return regs


def registers_written(instr: Instr) -> list[int]:
    op = BY_NAME[instr.op]
    return list(range(instr.d, instr.d + op.width)) if "d" in op.operands else []


def predicates_read(instr: Instr) -> list[int]:
    op = BY_NAME[instr.op]
    preds = [getattr(instr, {"pa": "a", "pb": "b", "pc": "c"}[k]) for k in op.operands if k in ("pa", "pb", "pc")]
    if instr.guard >= 0:
        preds.append(instr.guard)
    return preds


def predicates_written(instr: Instr) -> list[int]:
    return [instr.d] if "pd" in BY_NAME[instr.op].operands else []


def markdown_table() -> str:
    """The opcode table for docs/isa.md, generated from OPS."""
    lines = ["| code | name | operands | unit | latency class | meaning |", "|---:|---|---|---|---|---|"]
    for op in OPS:
        ops = ", ".join(op.operands) + (" (cmp in mod)" if op.mod == -1 else "")
        lines.append(f"| {op.code} | `{op.name}` | {ops} | {UNIT_NAMES[op.unit]} | {LAT_NAMES[op.latency]} | {op.doc} |")
    return "\n".join(lines)
