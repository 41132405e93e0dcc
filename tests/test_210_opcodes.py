"""One test per opcode row of isa.OPS, each run on the four backends of the shared suite (the
golden model, functional-only, timing, timing with jittered memory latency; simt_helpers.run_on
also checks every engine run against the golden model word for word and counter for counter).
Expected values are written out and derived in comments. test_2100 fails when a row of the
table has no test here (or no semantics in the golden model)."""
import math
import struct

import numpy as np
import pytest

from simt_sim import isa, naive
from simt_sim.builder import KernelBuilder
from simt_helpers import run_on

ROWS: dict[str, str] = {}  # opcode name -> the test that covers it


def covers(*names):
    def deco(fn):
        for n in names:
            assert n not in ROWS, f"{n} is covered twice"
            ROWS[n] = fn.__name__
        return fn
    return deco


def bits(v) -> int:
    """A test value as its 32-bit word: Python floats are float32 bits, ints two's complement."""
    if isinstance(v, float):
        return struct.unpack("<I", struct.pack("<f", v))[0]
    return int(v) & 0xFFFFFFFF


def words(values, n=32) -> np.ndarray:
    """values repeated over n lanes: lane L gets values[L % len(values)]."""
    return np.resize(np.array([bits(v) for v in values], np.uint32), n)


def executed(run, prog, name):
    """The row under test really ran (some lanes active) in this launch."""
    code = isa.BY_NAME[name].code
    pcs = [pc for pc in range(len(prog.code)) if prog.code[pc, isa.F_OP] == code]
    assert pcs and any(run.per_pc["thread_insts"][pc] > 0 for pc in pcs), f"{name} did not execute"


NAN = bits(float("nan"))  # 0x7fc00000, the quiet NaN numpy and the engine produce from a literal nan
DEFAULT_NAN = 0xFFC00000  # x86 SSE's default NaN for invalid operations (inf - inf, 0 * inf)
INF = math.inf

# ---- lane-wise ALU / SFU rows: out[lane] = op(a[L], b[L], c[L]), L = lane % len(a) -----------------------
# name: (a, b, c, expected, (b immediate, expected with it) or None). Integers are two's complement
# 32-bit words, floats float32. Derivations beside each row.
ALU_CASES = {
    "mov": (None, [5, -1, 0x7FFFFFFF], None, [5, -1, 0x7FFFFFFF], (42, [42])),
    # wraps: 0x7fffffff + 1 = 0x80000000; immediate 1000: 0x7fffffff + 1000 = 0x800003e7
    "iadd": ([1, 0x7FFFFFFF, -1, -5], [2, 1, 1, -7], None, [3, 0x80000000, 0, -12],
             (1000, [1001, 0x800003E7, 999, 995])),
    "isub": ([5, -2147483648, 0, 7], [3, 1, 1, 7], None, [2, 0x7FFFFFFF, -1, 0], None),
    # 65536^2 = 2^32 -> 0; 0x12345 * 0x10001 = 0x123462345 -> low word 0x23462345
    "imul": ([3, 65536, -2, 0x12345], [7, 65536, 3, 0x10001], None, [21, 0, -6, 0x23462345], None),
    # 3*7+1; 65536^2 + 5 = 5 (mod 2^32); -2*3+10; (-1)(-1)+0
    "imad": ([3, 65536, -2, -1], [7, 65536, 3, -1], [1, 5, 10, 0], [22, 5, 4, 1], None),
    # shift counts use b & 31: 33 -> 1; 3 << 31 keeps bit 31 only
    "shl": ([1, 1, 0x80000001, 3], [4, 33, 1, 31], None, [16, 2, 2, 0x80000000], (3, [8, 8, 8, 24])),
    # logical: the sign bit shifts in as 0; 40 & 31 = 8
    "shr": ([0x80000000, 0xFFFFFFFF, 256, 5], [31, 4, 40, 0], None, [1, 0x0FFFFFFF, 1, 5], None),
    # arithmetic: the sign bit is copied; 63 & 31 = 31; immediate 1 halves toward -inf
    "sra": ([-16, -1, 0x7FFFFFFF, -2147483648], [2, 31, 30, 63], None, [-4, -1, 1, -1],
            (1, [-8, -1, 0x3FFFFFFF, -1073741824])),
    "and": ([0xF0F0, -1, 0x12345678, 0], [0xFF00, 0x55, 0x0F0F0F0F, -1], None, [0xF000, 0x55, 0x02040608, 0], None),
    "or": ([0xF0, 0, 0x80000000, 5], [0x0F, 0, 1, 3], None, [0xFF, 0, 0x80000001, 7], None),
    "xor": ([0xFF, -1, 0x12345678, 7], [0x0F, 0x0F0F0F0F, 0x12345678, 0], None, [0xF0, 0xF0F0F0F0, 0, 7], None),
    "not": ([0, -1, 0x0F0F0F0F, 5], None, None, [-1, 0, 0xF0F0F0F0, -6], None),
    # signed: -1 < 1 and -2^31 is the smallest
    "imin": ([-1, 5, -2147483648, 7], [1, 3, 2147483647, 7], None, [-1, 3, -2147483648, 7], None),
    "imax": ([-1, 5, -2147483648, 7], [1, 3, 2147483647, 7], None, [1, 5, 2147483647, 7], None),
    # unsigned: -1 is 0xffffffff, the largest; 0x80000000 > 0x7fffffff
    "umin": ([-1, 5, 0x80000000, 0], [1, 3, 0x7FFFFFFF, 0], None, [1, 3, 0x7FFFFFFF, 0], None),
    "umax": ([-1, 5, 0x80000000, 0], [1, 3, 0x7FFFFFFF, 0], None, [0xFFFFFFFF, 5, 0x80000000, 0], (7, [-1, 7, 0x80000000, 7])),
    "imin3": ([5, -1, 10, 0], [3, 2, -20, 0], [4, -7, 30, -1], [3, -7, -20, -1], None),
    "imax3": ([5, -1, 10, 0], [3, 2, -20, 0], [4, -7, 30, -1], [5, 2, 30, 0], None),
    # max(min(a, b), c): max(3, 4), max(1, 0), max(-8, -10), and on float bits max(1.0f, 0.5f) = 1.0f
    "vminmax": ([5, 1, -3, 1.0], [3, 9, -8, 2.0], [4, 0, -10, 0.5], [4, 1, -8, 1.0], None),
    # min(max(a, b), c): min(5, 4), min(9, 0), min(-3, -10), min(2.0f, 0.5f) = 0.5f
    "vmaxmin": ([5, 1, -3, 1.0], [3, 9, -8, 2.0], [4, 0, -10, 0.5], [4, 0, -10, 0.5], None),
    # 0x12345678 has 1+1+2+1+2+2+3+1 = 13 set bits
    "popc": ([0, -1, 0x80000001, 0x12345678], None, None, [0, 32, 2, 13], None),
    # 1.0 + 2^-24 is a tie: rounds to even (1.0); inf + -inf is invalid; the smallest denormal doubles
    "fadd": ([1.5, 1.0, INF, 2.0 ** -149], [2.25, 2.0 ** -24, -INF, 2.0 ** -149], None,
             [3.75, 1.0, DEFAULT_NAN, 2.0 ** -148], (0.5, [2.0, 1.5, INF, 0.5])),
    # 1 - 1 = +0; -0 - 0 = -0; 1 + 3 * 2^-24 = 1 + 1.5 ulp is a tie between 1 + 2^-23 (odd mantissa)
    # and 1 + 2^-22 (even): to even
    "fsub": ([5.0, 1.0, -0.0, 1.0], [0.5, 1.0, 0.0, -3 * 2.0 ** -24], None, [4.5, 0.0, -0.0, 1.0 + 2.0 ** -22], None),
    # 1e20^2 overflows to inf; 0 * -inf is invalid
    "fmul": ([1.5, 1e20, -2.0, 0.0], [4.0, 1e20, 0.5, -INF], None, [6.0, INF, -1.0, DEFAULT_NAN], None),
    # (1 + 2^-12)^2 - 1 = 2^-11 + 2^-24 exactly (fmul then fadd would round the product to 1 + 2^-11
    # first and give 2^-11); 2*3 + 1; 1e40 (finite in float64) - inf; 3 * 0 + -0 = +0
    "ffma": ([1.0 + 2.0 ** -12, 2.0, 1e20, 3.0], [1.0 + 2.0 ** -12, 3.0, 1e20, 0.0], [-1.0, 1.0, -INF, -0.0],
             [2.0 ** -11 + 2.0 ** -24, 7.0, -INF, 0.0], None),
    # a NaN operand loses; signed zeros: the first operand is kept unless the second is smaller,
    # so fmin(+0, -0) = +0 and fmin(-0, +0) = -0 (Python's min order)
    "fmin": ([1.0, float("nan"), 2.0, 0.0, -0.0, -INF], [2.0, 3.0, float("nan"), -0.0, 0.0, 7.0], None,
             [1.0, 3.0, 2.0, 0.0, -0.0, -INF], None),
    "fmax": ([1.0, float("nan"), 2.0, 0.0, -0.0, -INF], [2.0, 3.0, float("nan"), -0.0, 0.0, 7.0], None,
             [2.0, 3.0, 2.0, 0.0, -0.0, 7.0], None),
    # bit operations on the sign: NaN payloads are kept
    "fabs": ([-1.5, -0.0, DEFAULT_NAN, -INF], None, None, [1.5, 0.0, NAN, INF], None),
    "fneg": ([1.5, 0.0, NAN, -INF], None, None, [-1.5, -0.0, DEFAULT_NAN, INF], None),
    # 2^24 + 1 and 2^24 + 3 are ties between floats 2 apart: to even (2^24, 2^24 + 4)
    "i2f": ([-16777217, 16777217, 16777219, -2147483648], None, None,
            [-16777216.0, 16777216.0, 16777220.0, -2147483648.0], None),
    # 0xffffffff rounds up to 2^32
    "u2f": ([-1, 16777217, 0x80000000, 3], None, None, [4294967296.0, 16777216.0, 2147483648.0, 3.0], None),
    # truncation toward zero, saturation at the int32 range, NaN -> 0; 2147483520 is the largest
    # float below 2^31
    "f2i": ([2.9, -2.9, 3e9, -3e9, float("nan"), INF, -0.5, 2147483520.0], None, None,
            [2, -2, 2147483647, -2147483648, 0, 2147483647, 0, 2147483520], None),
    # negatives (and -0, NaN) -> 0, saturation at 2^32 - 1; 4294967040 is the largest float below 2^32
    "f2u": ([3.99, -1.0, 5e9, float("nan"), 4294967040.0, INF, 0.5, -0.0], None, None,
            [3, 0, 4294967295, 0, 4294967040, 4294967295, 0, 0], None),
    # 1/3 correctly rounded is 0x3eaaaaab; 1/(+-0) = +-inf; 1/inf = 0
    "frcp": ([4.0, 0.0, -0.0, 3.0, INF, -0.5], None, None, [0.25, INF, -INF, 0x3EAAAAAB, 0.0, -2.0], None),
    # sqrt(2) = 0x3fb504f3; sqrt(-1) = NaN; sqrt(-0) = -0
    "fsqrt": ([4.0, 2.0, -1.0, -0.0, INF, 0.0], None, None, [2.0, 0x3FB504F3, NAN, -0.0, INF, 0.0], None),
    # 1/sqrt(2) = 0x3f3504f3; frsq(+-0) = +inf; negative -> NaN; 1/sqrt(inf) = 0
    "frsq": ([4.0, 0.0, -0.0, -4.0, 2.0, INF], None, None, [0.5, INF, INF, NAN, 0x3F3504F3, 0.0], None),
}


def _alu_kernel(name, imm):
    op = isa.BY_NAME[name]
    kinds = op.operands[1:]
    b = KernelBuilder(f"alu_{name.replace('.', '_')}")
    tid = b.global_thread_id()
    srcs = {}
    for k, param in (("a", "a"), ("b?", "b"), ("c", "c")):
        if k in kinds:
            srcs[k] = b.ld("global", b.imad(tid, 4, b.param(param)))
    ordered = [srcs[k] for k in kinds]
    r = b._alu(name, *ordered)
    out = b.param("out")
    b.st("global", b.imad(tid, 4, out), r)
    if imm is not None:
        ordered = [imm if k == "b?" else srcs[k] for k in kinds]
        b.st("global", b.imad(tid, 4, out), b._alu(name, *ordered), offset=4 * 32)
    return b.build()


@covers(*ALU_CASES)
@pytest.mark.parametrize("name", list(ALU_CASES))
def test_2101_lanewise_alu_and_sfu_rows(backend, name):
    a, bv, c, expected, imm = ALU_CASES[name]
    prog = _alu_kernel(name, None if imm is None else imm[0])
    inputs = {k: words(v) for k, v in (("a", a), ("b", bv), ("c", c)) if v is not None}
    run = run_on(backend, prog, inputs=inputs, out_words=64)
    got = run.out(64, np.uint32)
    assert list(got[:32]) == list(words(expected)), name
    if imm is not None:
        assert list(got[32:]) == list(words(imm[1])), f"{name} with an immediate"
    executed(run, prog, name)


@covers("sel")
def test_2102_sel(backend):
    b = KernelBuilder("sel")
    lane = b.s2r("laneid")
    odd = b.isetp("ne", b.and_(lane, 1), 0)
    r = b.sel(odd, b.imul(lane, 10), 7)  # register a on odd lanes, immediate b on even lanes
    r2 = b.sel(~odd, b.imul(lane, 10), 7)  # the builder swaps a and b for a negated predicate
    out = b.param("out")
    b.st("global", b.imad(lane, 4, out), r)
    b.st("global", b.imad(lane, 4, out), r2, offset=128)
    prog = b.build()
    run = run_on(backend, prog, out_words=64)
    got = run.out(64)
    L = np.arange(32)
    assert list(got[:32]) == list(np.where(L % 2 == 1, 10 * L, 7))
    assert list(got[32:]) == list(np.where(L % 2 == 0, 10 * L, 7))
    executed(run, prog, "sel")


# ---- compares: out = sum over the six compare codes k of (a <cmp_k> b) << k ------------------------------
# bit 0 eq, 1 ne, 2 lt, 3 le, 4 gt, 5 ge: "less" = ne|lt|le = 14, "equal" = eq|le|ge = 41,
# "greater" = ne|gt|ge = 50, "unordered" = ne only = 2
SETP_CASES = {
    # signed: -1 < 1, 5 > -3
    "isetp": ([1, 2, -1, 5], [2, 2, 1, -3], [14, 41, 14, 50]),
    # unsigned: 0xffffffff > 1, 5 < 0xfffffffd
    "usetp": ([1, 2, -1, 5], [2, 2, 1, -3], [14, 41, 50, 14]),
    # a NaN compares unordered; -0 == +0
    "fsetp": ([1.0, 2.0, float("nan"), -0.0, INF], [2.0, 2.0, 1.0, 0.0, 1e38], [14, 41, 2, 41, 50]),
}


@covers(*SETP_CASES)
@pytest.mark.parametrize("name", list(SETP_CASES))
def test_2103_compares_all_six_codes(backend, name):
    a, bv, expected = SETP_CASES[name]
    b = KernelBuilder(name)
    tid = b.global_thread_id()
    x = b.ld("global", b.imad(tid, 4, b.param("a")))
    y = b.ld("global", b.imad(tid, 4, b.param("b")))
    acc = b.mov(0)
    for k, cmp in enumerate(isa.CMP_NAMES):
        p = getattr(b, name)(cmp, x, y)
        b.iadd(acc, b.sel(p, 1 << k, 0), out=acc)
    b.st("global", b.imad(tid, 4, b.param("out")), acc)
    prog = b.build()
    run = run_on(backend, prog, inputs={"a": words(a), "b": words(bv)}, out_words=32)
    assert list(run.out(32)) == list(np.resize(expected, 32))
    executed(run, prog, name)


# ---- predicate logic: p = lane bit 0, q = lane bit 1; lanes 0..3 see (p, q) = 00, 10, 01, 11 -------------
@covers("pand", "por", "pxor", "pnot")
@pytest.mark.parametrize("name, expected", [("pand", [0, 0, 0, 1]), ("por", [0, 1, 1, 1]),
                                            ("pxor", [0, 1, 1, 0]), ("pnot", [1, 0, 1, 0])])
def test_2104_predicate_logic(backend, name, expected):
    b = KernelBuilder(name)
    lane = b.s2r("laneid")
    p = b.isetp("ne", b.and_(lane, 1), 0)
    q = b.isetp("ne", b.and_(lane, 2), 0)
    r = b.pnot(p) if name == "pnot" else getattr(b, name)(p, q)
    b.st("global", b.imad(lane, 4, b.param("out")), b.sel(r, 1, 0))
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == expected * 8
    executed(run, prog, name)


@covers("pset")
def test_2105_pset_writes_only_executing_lanes(backend):
    b = KernelBuilder("pset")
    lane = b.s2r("laneid")
    p = b.pset(True)
    b.pset(False, out=p, guard=b.isetp("lt", lane, 4))  # only lanes 0..3 clear p
    b.st("global", b.imad(lane, 4, b.param("out")), b.sel(p, 1, 0))
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [0] * 4 + [1] * 28
    executed(run, prog, "pset")


# ---- warp-wide rows ---------------------------------------------------------------------------------------------
@covers("vote.any", "vote.all", "ballot")
@pytest.mark.parametrize("name", ["vote.any", "vote.all", "ballot"])
def test_2106_votes_see_only_active_lanes(backend, name):
    b = KernelBuilder(name.replace(".", "_"))
    lane = b.s2r("laneid")
    v = b.mov(99)
    with b.if_(b.isetp("lt", lane, 8)):  # lanes 0..7 active
        five = b.isetp("eq", lane, 5)
        big = b.isetp("ge", lane, 20)  # true only on inactive lanes
        small = b.isetp("lt", lane, 8)
        if name == "vote.any":
            # any(lane == 5) = 1, any(lane >= 20) = 0 (lanes 20.. are not active)
            b.iadd(b.sel(b.vote_any(five), 10, 0), b.sel(b.vote_any(big), 1, 0), out=v)
        elif name == "vote.all":
            # all(lane < 8) = 1 over the active lanes; all(lane == 5) = 0
            b.iadd(b.sel(b.vote_all(small), 10, 0), b.sel(b.vote_all(five), 1, 0), out=v)
        else:
            # odd active lanes: 0b10101010 = 0xaa; lanes >= 20 never appear
            b.iadd(b.ballot(b.isetp("ne", b.and_(lane, 1), 0)), b.ballot(big), out=v)
    b.st("global", b.imad(lane, 4, b.param("out")), v)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    inside = {"vote.any": 10, "vote.all": 10, "ballot": 0xAA}[name]
    assert list(run.out(32)) == [inside] * 8 + [99] * 24
    executed(run, prog, name)


SHFL_CASES = {
    # x = 10 * lane. idx: register b = 31 - lane reverses; immediate 3 broadcasts lane 3
    "shfl.idx": (lambda b, x, lane: b.shfl_idx(x, b.isub(b.mov(31), lane)), [10 * (31 - L) for L in range(32)],
                 lambda b, x, lane: b.shfl_idx(x, 3), [30] * 32),
    # up by 3: lanes 0..2 keep their own value; register b = lane & 1 shifts odd lanes by one
    "shfl.up": (lambda b, x, lane: b.shfl_up(x, 3), [10 * L if L < 3 else 10 * (L - 3) for L in range(32)],
                lambda b, x, lane: b.shfl_up(x, b.and_(lane, 1)), [10 * (L - (L & 1)) for L in range(32)]),
    # down by 5: lanes 27..31 keep their own value
    "shfl.down": (lambda b, x, lane: b.shfl_down(x, 5), [10 * (L + 5) if L < 27 else 10 * L for L in range(32)],
                  None, None),
    # xor 1 swaps neighbours; register b = 33 is used as 33 & 31 = 1
    "shfl.xor": (lambda b, x, lane: b.shfl_xor(x, 16), [10 * (L ^ 16) for L in range(32)],
                 lambda b, x, lane: b.shfl_xor(x, b.mov(33)), [10 * (L ^ 1) for L in range(32)]),
}


@covers(*SHFL_CASES)
@pytest.mark.parametrize("name", list(SHFL_CASES))
def test_2107_shuffles(backend, name):
    f1, e1, f2, e2 = SHFL_CASES[name]
    b = KernelBuilder(name.replace(".", "_"))
    lane = b.s2r("laneid")
    out = b.param("out")
    x = b.imul(lane, 10)
    b.st("global", b.imad(lane, 4, out), f1(b, x, lane))
    if f2 is not None:
        b.st("global", b.imad(lane, 4, out), f2(b, x, lane), offset=128)
    # inside a divergent region only lanes 0..15 execute: a source lane >= 16 is not executing, so
    # the lane keeps its own value (idx 31 - lane, up 3, down 5, xor 16)
    y = b.mov(-1)
    with b.if_(b.isetp("lt", lane, 16)):
        b.mov(f1(b, x, lane), out=y)
    b.st("global", b.imad(lane, 4, out), y, offset=256)
    prog = b.build()
    run = run_on(backend, prog, out_words=96)
    got = run.out(96)
    assert list(got[:32]) == e1
    if f2 is not None:
        assert list(got[32:64]) == e2
    L = np.arange(32)
    src = {"shfl.idx": 31 - L, "shfl.up": L - 3, "shfl.down": L + 5, "shfl.xor": L ^ 16}[name]
    inside = np.where((src >= 0) & (src < 16), 10 * src, 10 * L)
    assert list(got[64:80]) == list(inside[:16]) and list(got[80:]) == [-1] * 16
    executed(run, prog, name)


@covers("s2r")
def test_2108_special_registers(backend):
    # grid 3 x 48 threads: warp 1 of each block has 16 lanes; the suite machine has 2 SMs and
    # room for all three blocks, so block b runs on SM b % 2
    names = ("laneid", "warpid", "tid", "ntid", "ctaid", "nctaid", "lanemask_lt", "smid", "gtid")
    b = KernelBuilder("sregs")
    c0 = b.s2r("clock")
    gtid = b.global_thread_id()
    base = b.imad(gtid, 4 * (len(names) + 1), b.param("out"))
    for k, n in enumerate(names):
        b.st("global", base, b.s2r(n), offset=4 * k)
    c1 = b.s2r("clock")
    # %clock is not architectural (cycles, or the golden model's instruction count): only its
    # monotonicity is compared
    b.st("global", base, b.sel(b.usetp("gt", c1, c0), 1, 0), offset=4 * len(names))
    prog = b.build()
    run = run_on(backend, prog, grid=3, block=48, out_words=3 * 48 * 10)
    got = run.out(3 * 48 * 10).reshape(3, 48, 10)
    for blk in range(3):
        for t in range(48):
            lane = t % 32
            assert list(got[blk, t]) == [lane, t // 32, t, 48, blk, 3, (1 << lane) - 1, blk % 2, 48 * blk + t, 1]
    executed(run, prog, "s2r")


@covers("ldparam")
def test_2109_ldparam(backend):
    b = KernelBuilder("params")
    b.declare_params("out", "i", "f", "neg")
    lane = b.s2r("laneid")
    out = b.param("out")
    for k, n in enumerate(("i", "f", "neg")):
        b.st("global", b.imad(lane, 4, out), b.param(n), offset=128 * k)
    prog = b.build()
    run = run_on(backend, prog, out_words=96, args={"i": 123456, "f": 1.5, "neg": -2})
    got = run.out(96, np.uint32)
    # ints as their 32-bit word, floats as float32 bits (1.5 = 0x3fc00000)
    assert set(got[:32]) == {123456} and set(got[32:64]) == {0x3FC00000} and set(got[64:]) == {0xFFFFFFFE}
    executed(run, prog, "ldparam")


# ---- memory rows ---------------------------------------------------------------------------------------------
LOADS = [op.name for op in isa.OPS if op.name.startswith("ld.")]
STORES = [op.name for op in isa.OPS if op.name.startswith("st.")]
ATOMS = [op.name for op in isa.OPS if op.name.startswith("atom.")]


@covers(*LOADS)
@pytest.mark.parametrize("name", LOADS)
def test_2110_loads(backend, name):
    # blocks of `width` words; thread t's block t of src is words t * w .. t * w + w - 1.
    # global / ro: thread t loads src block t + 1 (the offset field is one block).
    # local: thread t writes src block t + 1 into its own local array (scalar stores), loads it back.
    # shared: thread t writes src block t + 1 into shared block t; after a barrier it loads shared
    # block (t + 1) % 32, which thread (t + 1) % 32 wrote: src block (t + 1) % 32 + 1
    op = isa.BY_NAME[name]
    space, w = isa.SPACE_NAMES[isa.mod_space(op.mod)], op.width
    b = KernelBuilder(name.replace(".", "_"))
    tid = b.s2r("tid")
    src = b.param("src")
    out = b.param("out")
    mine = b.imad(tid, 4 * w, src)
    if space in ("global", "ro"):
        v = b.ld(space, mine, offset=4 * w, width=w)
    else:
        off = b.local(w) if space == "local" else b.shared(4 * 32 * w)
        own = b.mov(off) if space == "local" else b.imad(tid, 4 * w, b.mov(off))
        for k in range(w):
            b.st(space, own, b.ld("global", mine, offset=4 * (w + k)), offset=4 * k)
        if space == "shared":
            b.barrier()
            nxt = b.and_(b.iadd(tid, 1), 31)
            v = b.ld(space, b.imad(nxt, 4 * w, b.mov(off)), width=w)
        else:
            v = b.ld(space, own, width=w)
    dst = b.imad(tid, 4 * w, out)
    for k in range(w):
        b.st("global", dst, v if w == 1 else v[k], offset=4 * k)
    prog = b.build()
    src_words = np.arange(33 * w, dtype=np.uint32) * 7 + 1
    run = run_on(backend, prog, block=32, inputs={"src": src_words}, out_words=32 * w)
    blocks = src_words.reshape(33, w)
    t = np.arange(32)
    expected = blocks[(t + 1) % 32 + 1] if space == "shared" else blocks[t + 1]
    assert list(run.out(32 * w, np.uint32)) == list(expected.ravel())
    executed(run, prog, name)


@covers(*STORES)
@pytest.mark.parametrize("name", STORES)
def test_2111_stores(backend, name):
    # every lane of 2 blocks x 2 warps stores the words 1000 * gtid + k (k < width) at its
    # block tid; global stores go to out directly, local and shared ones are read back and copied
    op = isa.BY_NAME[name]
    space, w = isa.SPACE_NAMES[isa.mod_space(op.mod)], op.width
    b = KernelBuilder(name.replace(".", "_"))
    tid = b.s2r("tid")
    gtid = b.global_thread_id()
    vals = b.vreg(w) if w > 1 else b.reg()
    for k in range(w):
        b.iadd(b.imul(gtid, 1000), k, out=vals[k] if w > 1 else vals)
    out = b.param("out")
    if space == "global":
        b.st("global", b.imad(gtid, 4 * w, out), vals)
    else:
        off = b.local(w) if space == "local" else b.shared(4 * 64 * w)
        slot = b.mov(off) if space == "local" else b.imad(tid, 4 * w, b.mov(off))
        b.st(space, slot, vals)
        for k in range(w):
            b.st("global", b.imad(gtid, 4 * w, out), b.ld(space, slot, offset=4 * k), offset=4 * k)
    prog = b.build()
    run = run_on(backend, prog, grid=2, block=64, out_words=128 * w)
    expected = [1000 * t + k for t in range(128) for k in range(w)]
    assert list(run.out(128 * w)) == expected
    if space == "local":
        # local memory lies above the heap (heap end rounded up to 256 B), interleaved by lane: word
        # j of lane l of warp slot g is at local_base + ((g * local_words + j) * 32 + l) * 4. Block 0
        # runs on SM 0 (warp slots 0, 1), block 1 on SM 1 (slots 16, 17: 16 warp slots per SM)
        local_base = -(-(run.addrs["out"] + 4 * 128 * w) // 256) * 256
        mem = run.memory
        for t in range(128):
            blk, warp, lane = t // 64, (t % 64) // 32, t % 32
            g = 16 * blk + warp
            for j in range(w):
                assert mem[local_base // 4 + (g * w + j) * 32 + lane] == 1000 * t + j
    executed(run, prog, name)


# atomics: lanes 0..7 execute (a guard), even lanes on cell 0 and odd lanes on cell 1, in lane
# order. name suffix: (initial cells, value of lane L (b), compare of lane L for cas, old values by
# lane, final cells)
ATOM_CASES = {
    # cell 0: 100 +1 +3 +5 +7, cell 1: 200 +2 +4 +6 +8
    "add": ([100, 200], [1, 2, 3, 4, 5, 6, 7, 8], None, [100, 200, 101, 202, 104, 206, 109, 212], [116, 220]),
    # inc with bound 2: old >= 2 -> 0, else old + 1. cell 0: 1 -> 2 -> 0 -> 1 -> 2; cell 1: 0 -> 1 -> 2 -> 0 -> 1
    "inc": ([1, 0], [2] * 8, None, [1, 0, 2, 1, 0, 2, 1, 0], [2, 1]),
    # signed min. cell 0 with 5, 2, -1, 9: 3 -> 3 -> 2 -> -1 -> -1; cell 1 with -3, -7, 4, -10: 0 -> -3 -> -7 -> -7 -> -10
    "min": ([3, 0], [5, -3, 2, -7, -1, 4, 9, -10], None, [3, 0, 3, -3, 2, -7, -1, -7], [-1, -10]),
    # signed max (-3 < 0): cell 0: 3 -> 5 -> 5 -> 5 -> 9; cell 1: 0 -> 0 -> 0 -> 4 -> 4
    "max": ([3, 0], [5, -3, 2, -7, -1, 4, 9, -10], None, [3, 0, 5, 0, 5, 0, 5, 4], [9, 4]),
    # exchange with 10 * lane
    "exch": ([7, 8], [0, 10, 20, 30, 40, 50, 60, 70], None, [7, 8, 0, 10, 20, 30, 40, 50], [60, 70]),
    # cas(compare = lane, new = lane + 2): cell 0 goes 0 -> 2 -> 4 -> 6 -> 8, every compare matches;
    # cell 1 holds 2 and never equals the odd lanes' compare values
    "cas": ([0, 2], [2, 3, 4, 5, 6, 7, 8, 9], [0, 1, 2, 3, 4, 5, 6, 7], [0, 2, 2, 2, 4, 2, 6, 2], [8, 2]),
}


@covers(*ATOMS)
@pytest.mark.parametrize("name", ATOMS)
def test_2112_atomics_exact_old_values(backend, name):
    space, atom = name.split(".")[1:]
    init, values, compare, olds, final = ATOM_CASES[atom]
    b = KernelBuilder(name.replace(".", "_"))
    lane = b.s2r("laneid")
    cells = b.param("cells")
    val = b.ld("global", b.imad(lane, 4, b.param("vals")))
    cmpv = b.ld("global", b.imad(lane, 4, b.param("cmps")))
    if space == "shared":
        base = b.mov(b.shared(8))
        first = b.isetp("lt", lane, 2)
        b.st("shared", b.imad(lane, 4, base), b.ld("global", b.imad(lane, 4, cells), guard=first), guard=first)
        b.barrier()
    else:
        base = cells
    cell = b.imad(b.and_(lane, 1), 4, base)
    old = b.mov(-99)
    active = b.isetp("lt", lane, 8)
    if atom == "cas":
        b.atom(space, atom, cell, val, compare=cmpv, out=old, guard=active)
    else:
        b.atom(space, atom, cell, val, out=old, guard=active)
    b.st("global", b.imad(lane, 4, b.param("out")), old)
    if space == "shared":
        b.barrier()
        b.st("global", b.imad(lane, 4, cells), b.ld("shared", b.imad(lane, 4, base), guard=first), guard=first)
    prog = b.build()
    inputs = {"cells": words(init, 2), "vals": words(values), "cmps": words(compare or [0])}
    run = run_on(backend, prog, inputs=inputs, out_words=32)
    assert list(run.out(32)) == olds + [-99] * 24  # lanes 8..31 do not execute the atomic
    assert list(run.out(2, name="cells")) == final
    assert run.total("atomic_requests") == 1
    executed(run, prog, name)


# ---- control rows -----------------------------------------------------------------------------------------------
@covers("bra")
def test_2113_bra_uniform_and_divergent(backend):
    b = KernelBuilder("bra")
    lane = b.s2r("laneid")
    x = b.mov(0)
    with b.if_(b.isetp("lt", lane, 32)):  # uniform: every lane takes the then-path
        b.iadd(x, 1, out=x)
    with b.if_(b.isetp("lt", lane, 12)):  # divergent: 12 lanes then, 20 lanes else
        b.iadd(x, 10, out=x)
    with b.else_():
        b.iadd(x, 100, out=x)
    b.st("global", b.imad(lane, 4, b.param("out")), x)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [11] * 12 + [101] * 20
    # s2r, mov, isetp, @!p bra (uniform, not taken), iadd,   isetp, @!p bra (divergent)   7 x 32
    # then-path: iadd, bra END (uniform among its 12 lanes)                              2 x 12
    # else-path: iadd                                                                    1 x 20
    # ldparam, imad, st, exit                                                            4 x 32
    assert run.arch == {"other": {"warp_insts": 14, "thread_insts": 7 * 32 + 2 * 12 + 20 + 4 * 32,
                                  "pred_on_thread_insts": 5 * 32 + 0 + 20 + 2 * 12 + 20 + 4 * 32,
                                  "mem_requests": 1, "branches": 3, "divergent_branches": 1, "load_requests": 0,
                                  "store_requests": 1, "atomic_requests": 0}}
    executed(run, prog, "bra")


@covers("ssy")
def test_2114_ssy_loop_reconverges_after_the_loop(backend):
    b = KernelBuilder("ssy")
    lane = b.s2r("laneid")
    n = b.and_(lane, 3)  # lane L iterates L % 4 times
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, n)):
        b.iadd(acc, 5, out=acc)
        b.iadd(i, 1, out=i)
    # after the loop's ssy point every lane is active again: one full-width store
    b.st("global", b.imad(lane, 4, b.param("out")), acc)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [5 * (L % 4) for L in range(32)]
    # the store (pc of st.global) runs once with all 32 lanes
    st_pc = [pc for pc in range(len(prog.code)) if prog.code[pc, isa.F_OP] == isa.BY_NAME["st.global"].code][0]
    assert run.per_pc["warp_insts"][st_pc] == 1 and run.per_pc["thread_insts"][st_pc] == 32
    executed(run, prog, "ssy")


@covers("brk")
def test_2115_brk_leaves_the_loop(backend):
    b = KernelBuilder("brk")
    lane = b.s2r("laneid")
    i = b.mov(0)
    with b.loop():
        b.break_(guard=b.isetp("ge", i, b.and_(lane, 7)))  # lane L leaves after L % 8 iterations
        b.iadd(i, 2, out=i)
    b.st("global", b.imad(lane, 4, b.param("out")), i)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    # i grows by 2 until i >= L % 8: the first even number >= L % 8
    assert list(run.out(32)) == [(L % 8 + 1) // 2 * 2 for L in range(32)]
    executed(run, prog, "brk")


@covers("cont")
def test_2116_cont_skips_the_rest_of_the_body(backend):
    b = KernelBuilder("cont")
    lane = b.s2r("laneid")
    acc = b.mov(0)
    i = b.mov(0)
    with b.while_(lambda: b.isetp("lt", i, 6)):
        b.iadd(i, 1, out=i)
        b.continue_(guard=b.isetp("eq", b.and_(b.iadd(i, lane), 1), 0))  # skip when i + lane is even
        b.iadd(acc, i, out=acc)
    b.st("global", b.imad(lane, 4, b.param("out")), acc)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    # even lanes add the odd i of 1..6 (1 + 3 + 5 = 9), odd lanes the even ones (2 + 4 + 6 = 12)
    assert list(run.out(32)) == [9, 12] * 16
    executed(run, prog, "cont")


@covers("exit")
def test_2117_exit_removes_lanes(backend):
    b = KernelBuilder("exit")
    lane = b.s2r("laneid")
    out = b.imad(lane, 4, b.param("out"))
    b.st("global", out, b.mov(1))
    b.exit(guard=b.isetp("ge", lane, 20))  # lanes 20..31 stop here
    b.st("global", out, b.mov(2))
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [2] * 20 + [1] * 12
    # s2r, ldparam, imad, mov, st, isetp, exit: 7 x 32 lanes; mov, st, exit: 3 x 20 lanes
    assert run.total("warp_insts") == 10 and run.total("thread_insts") == 7 * 32 + 3 * 20
    executed(run, prog, "exit")


@covers("bar")
def test_2118_bar_orders_shared_memory_between_warps(backend):
    b = KernelBuilder("bar")
    tid = b.s2r("tid")
    sh = b.mov(b.shared(4 * 96))
    b.st("shared", b.imad(tid, 4, sh), b.imul(tid, 3))
    b.barrier()
    # thread t reads what thread (t + 32) % 96 wrote: another warp's value, visible after the barrier
    other = b.s2r("tid")
    b.iadd(other, 32, out=other)
    with b.if_(b.isetp("ge", other, 96)):
        b.isub(other, 96, out=other)
    b.st("global", b.imad(tid, 4, b.param("out")), b.ld("shared", b.imad(other, 4, sh)))
    prog = b.build()
    run = run_on(backend, prog, block=96, out_words=96)
    assert list(run.out(96)) == [3 * ((t + 32) % 96) for t in range(96)]
    executed(run, prog, "bar")


@covers("nop")
def test_2119_nop_does_nothing_but_counts(backend):
    b = KernelBuilder("nop")
    lane = b.s2r("laneid")
    x = b.mov(7)
    b.nop()
    b.nop()
    b.st("global", b.imad(lane, 4, b.param("out")), x)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [7] * 32
    # s2r, mov, nop, nop, ldparam, imad, st, exit
    assert run.total("warp_insts") == 8
    executed(run, prog, "nop")


@covers("warpsync")
def test_2120_warpsync_changes_no_value_but_counts(backend):
    b = KernelBuilder("warpsync")
    lane = b.s2r("laneid")
    x = b.mov(7)
    with b.if_(b.isetp("lt", lane, 20)):  # 20 lanes: the mask of the lanes that run it
        mask = b.ballot(b.pset(True))
        b.warpsync(mask)
        b.iadd(x, mask, out=x)
    b.st("global", b.imad(lane, 4, b.param("out")), x)
    prog = b.build()
    run = run_on(backend, prog, out_words=32)
    assert list(run.out(32)) == [7 + (1 << 20) - 1] * 20 + [7] * 12
    executed(run, prog, "warpsync")


def test_2100_every_opcode_row_has_a_test_and_golden_semantics():
    # a new row of isa.OPS fails here until it gets a test above and semantics in simt_sim/naive.py
    rows = [op.name for op in isa.OPS]
    assert sorted(ROWS) == sorted(rows), f"rows without a test: {sorted(set(rows) - set(ROWS))}"
    assert naive.implemented_ops() == set(rows)
    assert naive.ARCH_COUNTERS == ("warp_insts", "thread_insts", "pred_on_thread_insts", "mem_requests", "branches",
                                   "divergent_branches", "load_requests", "store_requests", "atomic_requests")
    # the ten rows no test executed before this suite existed are among them
    for name in ("umax", "sra", "fsqrt", "frsq", "u2f", "f2u", "fsub", "shfl.up", "pxor", "atom.global.min"):
        assert name in ROWS
