"""KernelBuilder: write kernels in Python with structured control flow; emits an encoded
Program whose every branch carries its reconvergence PC.

Control flow is structured, so reconvergence points are known when emitted:

    if_(p)/else_()   @!p bra ELSE (reconv END) ... bra END; ELSE: ... END:
    while_(cond)     ssy EXIT; HEAD: cond; @!p bra EXIT (reconv EXIT); [ssy CONT]; body;
                     CONT: bra HEAD; EXIT:
    break_()         brk EXIT    (lanes leave every stack entry above the loop's ssy entry)
    continue_()      cont CONT   (lanes wait at the loop's continue point)

`ssy CONT` is emitted only for loops that use continue_. Registers start at zero in every
thread. Operands may be registers or Python numbers (immediates; float ops take float bits).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from . import isa
from .program import Program


@dataclass(frozen=True)
class Reg:
    index: int


@dataclass(frozen=True)
class RegVec:
    base: int
    width: int

    def __getitem__(self, i: int) -> Reg:
        if not 0 <= i < self.width:
            raise IndexError(i)
        return Reg(self.base + i)

    def __iter__(self):
        return (Reg(self.base + i) for i in range(self.width))


@dataclass(frozen=True)
class Pred:
    index: int
    negated: bool = False

    def __invert__(self) -> "Pred":
        return Pred(self.index, not self.negated)


class Label:
    def __init__(self, name: str):
        self.name = name
        self.pos: int | None = None


class _Loop:
    def __init__(self, exit_label: Label, cont_label: Label, ssy_cont_index: int):
        self.exit_label = exit_label
        self.cont_label = cont_label
        self.ssy_cont_index = ssy_cont_index  # placeholder slot, dropped if continue_ unused
        self.uses_continue = False


class BuilderError(ValueError):
    pass


SPACES = {"global": isa.SPACE_GLOBAL, "local": isa.SPACE_LOCAL, "shared": isa.SPACE_SHARED, "ro": isa.SPACE_RO}
_VEC_SUFFIX = {1: "", 2: ".v2", 4: ".v4"}


class KernelBuilder:
    def __init__(self, name: str):
        self.name = name
        self._instrs: list[isa.Instr] = []
        self._targets: list[Label | None] = []
        self._reconvs: list[Label | None] = []
        self._placeholders: set[int] = set()
        self._n_regs = 0
        self._free_regs: list[int] = []
        self._n_preds = 0
        self._free_preds: list[int] = []
        self._scopes: list[tuple[list[int], list[int], list[tuple[int, int]]]] = []
        self._free_vecs: dict[int, list[int]] = {}
        self.regions = ["other"]
        self._region = 0
        self._loops: list[_Loop] = []
        self._pending_else: tuple[Label, Label, int] | None = None
        self.params: list[str] = []
        self.local_bytes = 0
        self.shared_bytes = 0

    # -- resources ------------------------------------------------------------------------------
    def reg(self) -> Reg:
        if self._free_regs:
            idx = self._free_regs.pop()
        else:
            idx, self._n_regs = self._n_regs, self._n_regs + 1
        if self._scopes:
            self._scopes[-1][0].append(idx)
        return Reg(idx)

    def vreg(self, width: int) -> RegVec:
        """`width` consecutive registers (vector loads/stores); recycled by scope() like scalars."""
        free = self._free_vecs.setdefault(width, [])
        if free:
            base = free.pop()
        else:
            base, self._n_regs = self._n_regs, self._n_regs + width
        if self._scopes:
            self._scopes[-1][2].append((base, width))
        return RegVec(base, width)

    def pred(self) -> Pred:
        if self._free_preds:
            idx = self._free_preds.pop()
        else:
            idx, self._n_preds = self._n_preds, self._n_preds + 1
        if self._scopes:
            self._scopes[-1][1].append(idx)
        return Pred(idx)

    @contextlib.contextmanager
    def scope(self):
        """Registers and predicates allocated inside are recycled on exit (temporaries)."""
        self._scopes.append(([], [], []))
        try:
            yield
        finally:
            regs, preds, vecs = self._scopes.pop()
            self._free_regs.extend(regs)
            self._free_preds.extend(preds)
            for base, width in vecs:
                self._free_vecs[width].append(base)

    def declare_params(self, *names: str) -> None:
        """Fix the parameter order up front (params are otherwise declared on first use)."""
        for name in names:
            if name not in self.params:
                self.params.append(name)

    def param(self, name: str) -> Reg:
        """Read kernel parameter `name` (declared on first use, in order) into a register."""
        if name not in self.params:
            self.params.append(name)
        return self._emit("ldparam", d=self.reg(), imm=self.params.index(name))

    def local(self, n_words: int) -> int:
        """Reserve a per-thread local array of n_words 32-bit words; returns its byte offset."""
        off = self.local_bytes
        self.local_bytes += 4 * n_words
        return off

    def shared(self, n_bytes: int, align: int = 16) -> int:
        off = -(-self.shared_bytes // align) * align
        self.shared_bytes = off + n_bytes
        return off

    @contextlib.contextmanager
    def region(self, name: str):
        if name not in self.regions:
            self.regions.append(name)
        saved, self._region = self._region, self.regions.index(name)
        try:
            yield
        finally:
            self._region = saved

    # -- emission ---------------------------------------------------------------------------------
    def _emit(self, opname: str, d=None, a=None, b=None, c=None, imm=0, guard: Pred | None = None,
              target: Label | None = None, reconv: Label | None = None, mod: int = 0):
        if self._pending_else is not None:
            self._pending_else = None
        op = isa.BY_NAME[opname]
        ins = isa.Instr(op=opname, region=self._region, mod=mod, imm=imm)
        ret = None
        if d is not None:
            ins.d = d.base if isinstance(d, RegVec) else d.index
            ret = d
        for field_name, val in (("a", a), ("c", c)):
            if val is not None:
                setattr(ins, field_name, self._reg_or_pred_index(val, opname))
        if b is not None:
            if isinstance(b, (Reg, Pred, RegVec)):
                ins.b = self._reg_or_pred_index(b, opname)
            else:
                ins.b_imm = True
                ins.imm = isa.f32_bits(b) if op.float_imm else int(b)
        if guard is not None:
            ins.guard, ins.guard_neg = guard.index, guard.negated
        self._instrs.append(ins)
        self._targets.append(target)
        self._reconvs.append(reconv)
        return ret

    @staticmethod
    def _reg_or_pred_index(val, opname):
        if isinstance(val, RegVec):
            return val.base
        if isinstance(val, (Reg, Pred)):
            return val.index
        raise BuilderError(f"{opname}: operand {val!r} must be a register here (only b may be an immediate)")

    def _bind(self, label: Label) -> None:
        label.pos = len(self._instrs)

    @property
    def pc(self) -> int:
        return len(self._instrs)

    # -- ALU --------------------------------------------------------------------------------------
    def _alu(self, opname, *srcs, out=None, guard=None):
        d = out if out is not None else self.reg()
        op = isa.BY_NAME[opname]
        kinds = [k for k in op.operands if k != "d"]
        kw = {}
        for kind, val in zip(kinds, srcs):
            if kind in ("a", "c", "b") and isinstance(val, (int, float)):
                # only b may be an immediate in the encoding: materialize the constant
                val = self.mov(float(val) if op.float_imm else val)
            kw[{"a": "a", "b?": "b", "b": "b", "c": "c", "pc": "c"}[kind]] = val
        if len(srcs) != len(kinds):
            raise BuilderError(f"{opname} takes {len(kinds)} operands, got {len(srcs)}")
        return self._emit(opname, d=d, guard=guard, **kw)

    def mov(self, b, out=None, guard=None):
        if isinstance(b, float):
            b = isa.f32_bits(b)
        return self._alu("mov", b, out=out, guard=guard)

    def __getattr__(self, name):
        # iadd, fmul, vminmax, ... : one method per ALU row of the opcode table
        opname = name.rstrip("_").replace("_", ".")  # and_ -> and, shfl_idx -> shfl.idx
        op = isa.BY_NAME.get(opname)
        if op is not None and op.unit in (isa.UNIT_ALU, isa.UNIT_SFU) and op.operands and op.operands[0] == "d":
            return lambda *srcs, out=None, guard=None: self._alu(opname, *srcs, out=out, guard=guard)
        raise AttributeError(name)

    def sel(self, p: Pred, a, b, out=None, guard=None):
        if p.negated:
            a, b = b, a
        return self._alu("sel", a, b, Pred(p.index), out=out, guard=guard)

    def s2r(self, sreg: str, out=None):
        return self._emit("s2r", d=out if out is not None else self.reg(), imm=isa.SREG_NAMES.index(sreg))

    def global_thread_id(self) -> Reg:
        return self.s2r("gtid")

    # -- compares and predicates --------------------------------------------------------------------
    def _setp(self, opname, cmp, a, b, out=None, guard=None):
        if cmp not in isa.CMP_NAMES:
            raise BuilderError(f"unknown compare {cmp!r}; use one of {isa.CMP_NAMES}")
        d = out if out is not None else self.pred()
        return self._emit(opname, d=d, a=a, b=b, mod=isa.CMP_NAMES.index(cmp), guard=guard)

    def isetp(self, cmp, a, b, out=None, guard=None):
        return self._setp("isetp", cmp, a, b, out, guard)

    def usetp(self, cmp, a, b, out=None, guard=None):
        return self._setp("usetp", cmp, a, b, out, guard)

    def fsetp(self, cmp, a, b, out=None, guard=None):
        return self._setp("fsetp", cmp, a, b, out, guard)

    def _plogic(self, opname, *srcs, out=None):
        d = out if out is not None else self.pred()
        srcs = list(srcs)
        for i, s in enumerate(srcs):  # fold a negated source into an explicit pnot
            if s.negated:
                srcs[i] = self._emit("pnot", d=self.pred(), a=Pred(s.index))
        return self._emit(opname, d=d, a=srcs[0], b=srcs[1] if len(srcs) > 1 else None)

    def pand(self, a: Pred, b: Pred, out=None):
        return self._plogic("pand", a, b, out=out)

    def por(self, a: Pred, b: Pred, out=None):
        return self._plogic("por", a, b, out=out)

    def pxor(self, a: Pred, b: Pred, out=None):
        return self._plogic("pxor", a, b, out=out)

    def pnot(self, a: Pred, out=None):
        if a.negated:
            return self._plogic("por", Pred(a.index), Pred(a.index), out=out)
        return self._plogic("pnot", a, out=out)

    def pset(self, value: bool, out=None, guard=None):
        return self._emit("pset", d=out if out is not None else self.pred(), imm=int(bool(value)), guard=guard)

    def vote_any(self, p: Pred, out=None):
        return self._emit("vote.any", d=out if out is not None else self.pred(), a=self._positive(p))

    def vote_all(self, p: Pred, out=None):
        return self._emit("vote.all", d=out if out is not None else self.pred(), a=self._positive(p))

    def ballot(self, p: Pred, out=None):
        return self._emit("ballot", d=out if out is not None else self.reg(), a=self._positive(p))

    def _positive(self, p: Pred) -> Pred:
        return self.pnot(Pred(p.index)) if p.negated else p

    # -- memory ------------------------------------------------------------------------------------
    def ld(self, space: str, addr: Reg, offset: int = 0, width: int = 1, out=None, guard=None):
        """Load `width` words from space[addr + offset]; returns a Reg (width 1) or RegVec."""
        d = out if out is not None else (self.reg() if width == 1 else self.vreg(width))
        return self._emit(f"ld.{space}{_VEC_SUFFIX[width]}", d=d, a=addr, imm=offset, guard=guard)

    def st(self, space: str, addr: Reg, value, offset: int = 0, guard=None):
        """Store a Reg (width 1) or RegVec (2 or 4 consecutive registers) to space[addr + offset]."""
        width = value.width if isinstance(value, RegVec) else 1
        if not isinstance(value, (Reg, RegVec)):
            raise BuilderError("st: value must be a register (mov an immediate into one first)")
        ins = isa.Instr(op=f"st.{space}{_VEC_SUFFIX[width]}")
        self._emit(ins.op, a=addr, b=value, imm=offset, guard=guard)

    def atom(self, space: str, op: str, addr: Reg, value, compare=None, offset: int = 0, out=None, guard=None):
        """Atomic `op` on space[addr + offset]; returns the old value."""
        d = out if out is not None else self.reg()
        if not isinstance(value, Reg):
            value = self.mov(value)
        if op == "cas":
            if not isinstance(compare, Reg):
                compare = self.mov(compare)
            # cas: d = old; [a] = (old == b) ? c : old, with b = compare, c = new value
            return self._emit(f"atom.{space}.cas", d=d, a=addr, b=compare, c=value, imm=offset, guard=guard)
        return self._emit(f"atom.{space}.{op}", d=d, a=addr, b=value, imm=offset, guard=guard)

    # -- control flow ----------------------------------------------------------------------------
    def _branch(self, target: Label, guard: Pred | None, reconv: Label):
        self._emit("bra", guard=guard, target=target, reconv=reconv)

    @contextlib.contextmanager
    def if_(self, cond: Pred):
        else_label, end_label = Label("else"), Label("endif")
        self._branch(else_label, ~cond, end_label)
        yield
        self._bind(else_label)
        self._bind(end_label)
        self._pending_else = (else_label, end_label, len(self._instrs))

    @contextlib.contextmanager
    def else_(self):
        pending = self._pending_else
        if pending is None or pending[2] != len(self._instrs):
            raise BuilderError("else_() must directly follow an if_() block")
        else_label, end_label, _ = pending
        self._pending_else = None
        self._branch(end_label, None, end_label)  # the if-part skips the else-part (uniform)
        self._bind(else_label)
        yield
        self._bind(end_label)

    @contextlib.contextmanager
    def while_(self, cond=None):
        """Loop while cond() (a callable emitting the test and returning a Pred) holds; cond=None
        loops until break_()."""
        head, cont, exit_ = Label("loop"), Label("continue"), Label("endloop")
        self._emit("ssy", target=exit_)
        self._bind(head)
        if cond is not None:
            p = cond()
            if not isinstance(p, Pred):
                raise BuilderError("while_ condition must return a predicate")
            self._branch(exit_, ~p, exit_)
        self._emit("ssy", target=cont)
        self._placeholders.add(len(self._instrs) - 1)
        loop = _Loop(exit_, cont, len(self._instrs) - 1)
        self._loops.append(loop)
        try:
            yield loop
        finally:
            self._loops.pop()
        self._bind(cont)
        if loop.uses_continue:
            self._placeholders.discard(loop.ssy_cont_index)
        self._branch(head, None, head)
        self._bind(exit_)

    def loop(self):
        return self.while_(None)

    def break_(self, guard: Pred | None = None):
        if not self._loops:
            raise BuilderError("break_() outside a loop")
        self._emit("brk", guard=guard, target=self._loops[-1].exit_label)

    def continue_(self, guard: Pred | None = None):
        if not self._loops:
            raise BuilderError("continue_() outside a loop")
        self._loops[-1].uses_continue = True
        self._emit("cont", guard=guard, target=self._loops[-1].cont_label)

    def exit(self, guard: Pred | None = None):
        self._emit("exit", guard=guard)

    def barrier(self):
        self._emit("bar")

    def nop(self):
        self._emit("nop")

    def warpsync(self, mask: Reg):
        """CUDA's __syncwarp(mask) / sm_90's WARPSYNC: timing only (latency class sync)."""
        self._emit("warpsync", a=mask)

    # -- finishing --------------------------------------------------------------------------------
    def build(self) -> Program:
        if self._loops:
            raise BuilderError("unclosed loop")
        if not self._instrs or self._instrs[-1].op != "exit" or self._instrs[-1].guard >= 0:
            self.exit()
        # drop unused continue placeholders, shifting label positions behind them
        keep = [i for i in range(len(self._instrs)) if i not in self._placeholders]
        new_index = {old: new for new, old in enumerate(keep)}
        new_index[len(self._instrs)] = len(keep)

        def resolve(label: Label | None) -> int:
            if label is None:
                return -1
            if label.pos is None:
                raise BuilderError(f"label {label.name} never bound")
            pos = label.pos
            while pos not in new_index:  # a label on a dropped placeholder moves to the next kept one
                pos += 1
            return new_index[pos]

        rows = []
        for i in keep:
            ins = self._instrs[i]
            ins.target = resolve(self._targets[i])
            ins.reconv = resolve(self._reconvs[i])
            rows.append(isa.encode(ins))
        return Program(name=self.name, code=np.array(rows, dtype=np.int32), n_regs=max(1, self._n_regs),
                       n_preds=max(1, self._n_preds), regions=list(self.regions), local_bytes=self.local_bytes,
                       shared_bytes=self.shared_bytes, params=list(self.params))
