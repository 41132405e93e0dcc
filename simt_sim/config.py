"""GPUConfig: every tunable of the simulated machine, validated, with presets.

Times and bandwidths are given in their own clock domain (core, L2, DRAM); `derived()` turns
them into core cycles for the engine. Raising `core_mhz` by 20% therefore makes DRAM look 20%
slower in core cycles, raising `dram_mhz` by 20% makes it 20% faster: the limiter analysis.

Sources (cited per preset below):
  [NV-F]  NVIDIA, "Fermi Compute Architecture Whitepaper" (GF100/GF110 SM: 32 cores, 2 schedulers,
          16 LD/ST, 4 SFU, 64 KB L1/shared split 16/48, 768 KB L2, 48 warps, 8 blocks, 32K regs).
  [NV-K]  NVIDIA, "Kepler GK110 whitepaper" and "GeForce GTX 680 whitepaper" (GK104 SMX: 192 cores,
          4 schedulers with 2 dispatch units each, 32 SFU, 32 LD/ST, 64 warps, 16 blocks, 64K regs,
          48 KB read-only/texture cache, 512 KB L2).
  [NV-H]  NVIDIA, "H100 Tensor Core GPU Architecture" whitepaper (SXM5: 132 SMs, 128 FP32 lanes,
          4 partitions, 64 warps, 32 blocks, 64K regs, 256 KB L1/shared, 50 MB L2, 3.35 TB/s HBM3).
  [SPEC]  Vendor product specification pages (clocks, bus width, memory bandwidth).
  [MC16]  Mei & Chu, "Dissecting GPU Memory Hierarchy through Microbenchmarking", IEEE TPDS 2016:
          Fermi/Kepler L1/texture/L2/DRAM hit latencies and shared-memory latency (approximate
          values read from their latency plots; the H100 device experiment re-measures).
  [WONG]  Wong et al., "Demystifying GPU Microarchitecture through Microbenchmarking", ISPASS 2010
          (dependent-issue ALU latency ~24 cycles on GT200; Fermi ~18-22, Kepler ~9-11 reported by
          later studies).
  [LUO24] Luo et al., "Benchmarking and Dissecting the Nvidia Hopper GPU Architecture", IPDPS 2024
          (H100 L1 ~33, L2 ~260, DRAM ~480-650 cycles; approximate).
"""
from __future__ import annotations

import dataclasses
import json
import math
import numbers
from dataclasses import dataclass

POLICIES = ("lrr", "gto", "two_level")


class ConfigError(ValueError):
    pass


# -- per-field type and range rules (one row per GPUConfig field; tests/test_820 checks that
# every field has one). A rule is (kind, minimum): kind "int" (an integer, not a bool),
# "number" (an int or float, finite, not a bool), "bool", "str" (a non-empty string); the
# value must be >= minimum, or > 0 when minimum is POSITIVE. Choices and relations between
# fields (cache geometry, policies, multiples) are checked after every field passed its row.
POSITIVE = "positive"
_KIND_TEXT = {"int": "integer", "number": "number"}
FIELD_RULES = {
    "name": ("str", None),
    "n_sm": ("int", POSITIVE), "max_warps_per_sm": ("int", POSITIVE), "max_blocks_per_sm": ("int", POSITIVE),
    "max_threads_per_block": ("int", POSITIVE), "n_schedulers": ("int", POSITIVE),
    "policy": ("str", None), "two_level_active": ("int", POSITIVE), "dual_issue": ("bool", None),
    "alu_lanes_per_scheduler": ("number", POSITIVE), "sfu_lanes_per_scheduler": ("number", POSITIVE),
    "ldst_lanes_per_scheduler": ("number", POSITIVE), "branch_ii": ("number", POSITIVE),
    "issue_interval": ("int", POSITIVE), "registers_per_sm": ("int", POSITIVE),
    "max_registers_per_thread": ("int", POSITIVE), "register_alloc_unit": ("int", POSITIVE),
    "shared_per_sm": ("int", 0), "shared_alloc_unit": ("int", POSITIVE), "simt_stack_depth": ("int", POSITIVE),
    "alu_latency": ("int", 1), "mul_latency": ("int", 1), "sfu_latency": ("int", 1), "branch_latency": ("int", 1),
    "taken_branch_latency": ("int", 0), "divergent_branch_latency": ("int", 0), "const_latency": ("int", 0),
    "branch_issue_delay": ("int", 0), "warpsync_latency": ("int", 1),
    "barrier_latency": ("int", 1), "shared_latency": ("int", 1), "shared_atomic_cycles": ("int", 0),
    "shared_banks": ("int", POSITIVE),
    "core_mhz": ("number", POSITIVE), "l2_mhz": ("number", POSITIVE),  # l2_mhz may also be None
    "dram_mhz": ("number", POSITIVE),
    "l1_bytes": ("int", POSITIVE), "l1_line": ("int", POSITIVE), "l1_ways": ("int", POSITIVE),
    "l1_hit_latency": ("int", 1), "l1_caches_global": ("bool", None), "l1_caches_local": ("bool", None),
    "ro_enabled": ("bool", None), "ro_via_l1": ("bool", None),
    "ro_bytes": ("int", POSITIVE), "ro_line": ("int", POSITIVE), "ro_ways": ("int", POSITIVE),
    "ro_hit_latency": ("int", 1), "mshrs_per_sm": ("int", POSITIVE), "replays": ("bool", None),
    "l1_tag_line_bytes": ("int", POSITIVE), "l1_tag_cycles_per_line": ("number", 0),
    "l1_tag_line_spacing": ("number", 0), "l1_load_cycles_per_word": ("number", 0),
    "l1_vector_load_latency": ("number", 0), "l1_load_group_latency": ("number", 0),
    "l1_data_stage_pipelined": ("bool", None), "l1_bank_conflicts": ("bool", None),
    "l1_tag_small_lines_per_cycle": ("number", POSITIVE), "l1_tag_lines_per_cycle": ("number", POSITIVE),
    "l1_tag_request_cycles": ("number", 0), "l1_sched_load_latency": ("number", 0),
    "l1_sched_load_free": ("int", 0), "l1_sched_load_max": ("number", 0),
    "sector_bytes": ("int", POSITIVE),
    "l2_bytes": ("int", POSITIVE), "l2_line": ("int", POSITIVE), "l2_ways": ("int", POSITIVE),
    "l2_banks": ("int", POSITIVE), "l2_hit_latency": ("int", 1), "l2_bank_bytes_per_cycle": ("number", POSITIVE),
    "l2_atomic_cycles": ("number", 0),
    "dram_channels": ("int", POSITIVE), "dram_bytes_per_cycle": ("number", POSITIVE), "dram_latency": ("int", 0),
    "dram_interleave": ("int", POSITIVE),
    "max_cycles": ("int", POSITIVE), "no_progress_cycles": ("int", POSITIVE),
}
OPTIONAL_FIELDS = {"l2_mhz"}  # None allowed (the L2 runs on the core clock)


def field_problem(name: str, value, rule) -> str | None:
    """Why `value` breaks field `name`'s rule (a message), or None."""
    kind, minimum = rule
    if value is None and name in OPTIONAL_FIELDS:
        return None
    if kind == "bool":
        return None if isinstance(value, bool) else f"{name} must be True or False, got {value!r}"
    if kind == "str":
        return None if isinstance(value, str) and value else f"{name} must be a non-empty string, got {value!r}"
    noun = _KIND_TEXT[kind]
    what = f"a positive {noun}" if minimum == POSITIVE else f"{'an' if kind == 'int' else 'a'} {noun} >= {minimum}"
    is_type = isinstance(value, numbers.Integral if kind == "int" else numbers.Real) and not isinstance(value, bool)
    if not is_type or (kind == "number" and not math.isfinite(value)) \
            or (value <= 0 if minimum == POSITIVE else value < minimum):
        return f"{name} must be {what}, got {value!r}"
    return None


def _pow2(x: int) -> bool:
    return x > 0 and (x & (x - 1)) == 0


@dataclass(frozen=True)
class GPUConfig:
    name: str = "custom"
    # -- SMs and scheduling --------------------------------------------------------------------------
    n_sm: int = 2
    max_warps_per_sm: int = 48
    max_blocks_per_sm: int = 8
    max_threads_per_block: int = 1024
    n_schedulers: int = 2
    policy: str = "gto"
    two_level_active: int = 8  # warps in the active set of the two-level scheduler
    dual_issue: bool = False
    alu_lanes_per_scheduler: float = 16.0  # initiation interval = 32 / lanes
    sfu_lanes_per_scheduler: float = 2.0
    ldst_lanes_per_scheduler: float = 8.0
    branch_ii: float = 1.0
    issue_interval: int = 1  # cycles between two issue slots of one scheduler
    registers_per_sm: int = 32768
    max_registers_per_thread: int = 63
    register_alloc_unit: int = 64  # registers per warp are rounded up to this
    shared_per_sm: int = 16 * 1024
    shared_alloc_unit: int = 128
    simt_stack_depth: int = 32
    # -- latencies (core cycles) ---------------------------------------------------------------------
    alu_latency: int = 18
    mul_latency: int = 20
    sfu_latency: int = 36
    branch_latency: int = 4
    # a warp's next issue after a bra that jumps (all its active lanes take it) / that splits the warp;
    # 0: branch_latency (the H100 and H200 presets set them from the device's measurements)
    taken_branch_latency: int = 0
    divergent_branch_latency: int = 0
    # a guarded (conditional) bra issues at least this many cycles after its warp's previous instruction
    # (nvcc's sm_90 control codes wait 11-13 cycles before most branches, results/h100/sass_control.json.gz;
    # unguarded ones are the simulator's loop back-edges, which nvcc's rotated loops do not have); 0: off
    branch_issue_delay: int = 0
    # ldparam (a kernel parameter from the constant bank); 0: alu_latency (the H100 and H200 presets: the
    # dependent LDC the device measured, 34 cycles, docs/hardware_correlation.md)
    const_latency: int = 0
    # a warp's next issue after a warpsync (latency class sync): nvcc's stall count after sm_90's WARPSYNC
    # (7 in the speculative ports, results/h100/sass_control.json.gz); 1: no wait beyond the issue
    warpsync_latency: int = 1
    barrier_latency: int = 4
    shared_latency: int = 50
    shared_atomic_cycles: int = 4
    shared_banks: int = 32
    # -- clocks (MHz) -----------------------------------------------------------------------------------
    core_mhz: float = 1215.0
    l2_mhz: float | None = None  # None: the L2 runs on the core clock
    dram_mhz: float = 853.5
    # -- L1 and read-only caches (per SM) -----------------------------------------------------------------
    l1_bytes: int = 48 * 1024
    l1_line: int = 128
    l1_ways: int = 6
    l1_hit_latency: int = 45
    l1_caches_global: bool = True
    l1_caches_local: bool = True
    ro_enabled: bool = True
    ro_via_l1: bool = False  # unified L1/texture (Volta and later)
    ro_bytes: int = 12 * 1024
    ro_line: int = 32
    ro_ways: int = 6
    ro_hit_latency: int = 110
    mshrs_per_sm: int = 32
    # The L1 tag stage (Volta and later): one stage per SM, shared by its schedulers, looks up the
    # distinct `l1_tag_line_bytes` lines of each global / local / read-only request, spending
    # `l1_tag_cycles_per_line` SM cycles on each (0: not modelled, as for Fermi and Kepler, whose
    # replays already serialize a request's lines); the lines of one request reach the cache
    # `l1_tag_line_spacing` cycles apart (the extra latency of a divergent request).
    l1_tag_line_bytes: int = 128
    l1_tag_cycles_per_line: float = 0.0
    l1_tag_line_spacing: float = 1.0
    # The L1 data stage (Hopper), beside the tag stage and busy with it: a global / local / read-only load
    # returns one 32-bit word per lane per `l1_load_cycles_per_word` SM cycles, whatever its active lanes
    # or lines (a 16-B load: 4 words), so a request holds the stage for max(its tag lines, its data) cycles;
    # a vector (8- / 16-B) load's data (hit or miss) arrive `l1_vector_load_latency` cycles later than a
    # 32-bit one's, and `l1_load_group_latency` later for each further group of 128 B / width lanes with
    # an active lane (0: not modelled).
    l1_load_cycles_per_word: float = 0.0
    l1_vector_load_latency: float = 0.0
    l1_load_group_latency: float = 0.0
    # False: the tag and data stages are one resource, a load holding it max(tag lines, data) cycles;
    # True: the data stage is a stage of its own beside the tag stage, with its own queue that a request
    # joins when its tag lookups start (the data of its first line follow its first lookup), so one
    # request's tag lookups overlap another's data, and a load whose data wait behind earlier requests'
    # data arrives that much later.
    l1_data_stage_pipelined: bool = False
    # False: a request holds the tag stage `l1_tag_cycles_per_line` per distinct line, and its lines reach
    # the cache `l1_tag_line_spacing` apart. True (one stage only): the stage's cost is set by the L1's 32
    # data banks, so that lines whose words lie in different banks share a cycle: a request holds it
    # max(T(lines), bank wavefronts x l1_tag_cycles_per_line, words per lane x l1_load_cycles_per_word),
    # a bank wavefront being one of the distinct 32-bit words that share its busiest bank, and T(k) =
    # min(k / l1_tag_small_lines_per_cycle, l1_tag_request_cycles + k / l1_tag_lines_per_cycle) the tag
    # lookups of k lines; its k-th line reaches the cache at max(its bank wavefront x
    # l1_tag_line_spacing, k / l1_tag_lines_per_cycle) after the request's start.
    l1_bank_conflicts: bool = False
    l1_tag_small_lines_per_cycle: float = 2.0
    l1_tag_lines_per_cycle: float = 4.0
    l1_tag_request_cycles: float = 1.0
    # A global / local / read-only load through the tag stage arrives `l1_sched_load_latency` cycles later
    # for each load of its own scheduler still in flight beyond the first `l1_sched_load_free`, at most
    # `l1_sched_load_max` later (0: not modelled): the GPU's L1 hit latency grows with one scheduler's
    # loads in flight, not the SM's.
    l1_sched_load_latency: float = 0.0
    l1_sched_load_free: int = 1
    l1_sched_load_max: float = 17.0
    replays: bool = True  # every transaction after the first costs an issue slot (Fermi/Kepler)
    sector_bytes: int = 32
    # -- L2 (shared, banked by address) -------------------------------------------------------------------
    l2_bytes: int = 768 * 1024
    l2_line: int = 128
    l2_ways: int = 8
    l2_banks: int = 6
    l2_hit_latency: int = 310  # L2 clocks, round trip from the SM
    l2_bank_bytes_per_cycle: float = 32.0  # L2 clocks
    l2_atomic_cycles: float = 2.0  # L2 clocks per serialized same-address atomic
    # -- DRAM ----------------------------------------------------------------------------------------------
    dram_channels: int = 6
    dram_bytes_per_cycle: float = 192.0  # all channels together, per DRAM clock
    dram_latency: int = 200  # DRAM clocks beyond the L2 hit latency
    dram_interleave: int = 256
    # -- watchdog ---------------------------------------------------------------------------------------------
    max_cycles: int = 2_000_000_000
    no_progress_cycles: int = 2_000_000

    def __post_init__(self):
        self.validate()

    # -- validation ----------------------------------------------------------------------------------
    def validate(self) -> None:
        def need(cond, msg):
            if not cond:
                raise ConfigError(f"GPUConfig {self.name!r}: {msg}")

        for f in dataclasses.fields(self):
            rule = FIELD_RULES.get(f.name)
            need(rule is not None, f"field {f.name} has no validation rule (add a row to config.FIELD_RULES)")
            problem = field_problem(f.name, getattr(self, f.name), rule)
            need(problem is None, problem)
        need(self.max_warps_per_sm % self.n_schedulers == 0, "max_warps_per_sm must be a multiple of n_schedulers")
        need(self.policy in POLICIES, f"policy must be one of {POLICIES}")
        for prefix in ("l1", "ro", "l2"):
            size, line, ways = (getattr(self, f"{prefix}_{k}") for k in ("bytes", "line", "ways"))
            need(_pow2(line) and line >= 32, f"{prefix}_line must be a power of two >= 32")
            need(ways > 0 and size % (line * ways) == 0, f"{prefix}_bytes must be a multiple of line * ways")
            sets = size // (line * ways) // (self.l2_banks if prefix == "l2" else 1)
            need(sets > 0 and _pow2(sets), f"{prefix} must have a power-of-two number of sets (got {sets})")
        need(_pow2(self.sector_bytes) and self.sector_bytes <= min(self.l1_line, self.l2_line),
             "sector_bytes must be a power of two no larger than the lines")
        need(_pow2(self.l1_tag_line_bytes) and self.l1_tag_line_bytes >= self.sector_bytes,
             "l1_tag_line_bytes must be a power of two no smaller than sector_bytes")
        need((self.l1_load_cycles_per_word == 0 and self.l1_vector_load_latency == 0 and self.l1_load_group_latency == 0
              and not self.l1_data_stage_pipelined)
             or self.l1_tag_cycles_per_line > 0, "l1_load_cycles_per_word, l1_vector_load_latency, "
             "l1_load_group_latency and l1_data_stage_pipelined need the L1 tag stage (l1_tag_cycles_per_line > 0): the data stage is its partner")
        need(not self.l1_bank_conflicts or (self.l1_tag_cycles_per_line > 0 and not self.l1_data_stage_pipelined),
             "l1_bank_conflicts needs the L1 tag stage (l1_tag_cycles_per_line > 0) as one stage "
             "(l1_data_stage_pipelined False)")
        need(self.l1_sched_load_latency == 0 or self.l1_tag_cycles_per_line > 0,
             "l1_sched_load_latency needs the L1 tag stage (l1_tag_cycles_per_line > 0)")
        need(self.shared_banks in (16, 32), "shared_banks must be 16 or 32")
        need(self.two_level_active >= 1, "two_level_active must be >= 1")
        need(_pow2(self.dram_interleave) and self.dram_interleave >= self.l2_line, "dram_interleave: power of two >= l2_line")

    # -- copies, domains, serialization -----------------------------------------------------------------
    def with_(self, **overrides) -> "GPUConfig":
        bad = set(overrides) - {f.name for f in dataclasses.fields(self)}
        if bad:
            raise ConfigError(f"unknown GPUConfig fields: {sorted(bad)}")
        return dataclasses.replace(self, **overrides)

    @property
    def l2_clock_mhz(self) -> float:
        return self.core_mhz if self.l2_mhz is None else self.l2_mhz

    def derived(self) -> dict:
        """Everything in core cycles (what the engine reads)."""
        core = self.core_mhz
        l2 = self.l2_clock_mhz
        dram = self.dram_mhz
        return {
            "l2_hit": self.l2_hit_latency * core / l2,
            "l2_cycles_per_byte": 1.0 / self.l2_bank_bytes_per_cycle * core / l2,
            "l2_atomic": self.l2_atomic_cycles * core / l2,
            "dram_latency": self.dram_latency * core / dram,
            "dram_bytes_per_core_cycle_per_channel": self.dram_bytes_per_cycle / self.dram_channels * dram / core,
            "peak_dram_bytes_per_core_cycle": self.dram_bytes_per_cycle * dram / core,
            "peak_dram_gbps": self.dram_bytes_per_cycle * dram * 1e6 / 1e9,
        }

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GPUConfig":
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    # -- occupancy (as the CUDA occupancy calculator does it) ---------------------------------------
    def occupancy(self, threads_per_block: int, regs_per_thread: int, shared_per_block: int) -> dict:
        if not 1 <= threads_per_block <= self.max_threads_per_block:
            raise ConfigError(f"block of {threads_per_block} threads: must be 1..{self.max_threads_per_block}")
        if regs_per_thread > self.max_registers_per_thread:
            raise ConfigError(f"kernel needs {regs_per_thread} registers per thread; {self.name} allows at most "
                              f"{self.max_registers_per_thread}")
        warps = -(-threads_per_block // 32)
        regs_per_warp = -(-regs_per_thread * 32 // self.register_alloc_unit) * self.register_alloc_unit
        shared = -(-shared_per_block // self.shared_alloc_unit) * self.shared_alloc_unit if shared_per_block else 0
        limits = {
            "blocks": self.max_blocks_per_sm,
            "warps": self.max_warps_per_sm // warps,
            "registers": self.registers_per_sm // (regs_per_warp * warps),
            "shared": self.shared_per_sm // shared if shared else self.max_blocks_per_sm,
        }
        blocks = min(limits.values())
        if blocks == 0:
            which = [k for k, v in limits.items() if v == 0]
            raise ConfigError(f"a block of {threads_per_block} threads x {regs_per_thread} registers, "
                              f"{shared_per_block} B shared does not fit one SM of {self.name} (limited by {which})")
        limiter = min(limits, key=lambda k: limits[k])
        return {"blocks_per_sm": blocks, "warps_per_block": warps, "limiter": limiter, "limits": limits,
                "theoretical_occupancy": blocks * warps / self.max_warps_per_sm}


# ---------------------------------------------------------------------------------------------------------
# Presets. Latencies are in the domain named by the field.

GTX590 = GPUConfig(
    name="GTX590",  # one GF110 of the dual-GPU board [SPEC]: 16 SMs, shader clock 1215 MHz
    n_sm=16, max_warps_per_sm=48, max_blocks_per_sm=8, n_schedulers=2,  # [NV-F]
    alu_lanes_per_scheduler=16.0, sfu_lanes_per_scheduler=2.0, ldst_lanes_per_scheduler=8.0,  # 32/4/16 per SM [NV-F]
    issue_interval=2,  # cycles are shader clocks; a Fermi scheduler issues once per core clock (2 shader clocks)
    registers_per_sm=32768, max_registers_per_thread=63, register_alloc_unit=64, shared_per_sm=16 * 1024,  # [NV-F]
    alu_latency=18, mul_latency=20, sfu_latency=36,  # [WONG]-style dependent-issue latencies for Fermi
    core_mhz=1215.0, dram_mhz=853.5,  # [SPEC] 3414 MT/s GDDR5
    l1_bytes=48 * 1024, l1_line=128, l1_ways=6, l1_hit_latency=45,  # 48 KB L1 config [NV-F], hit [MC16]
    ro_bytes=12 * 1024, ro_line=32, ro_ways=6, ro_hit_latency=110,  # texture cache [MC16]
    l2_bytes=768 * 1024, l2_line=32, l2_ways=8, l2_banks=6, l2_hit_latency=310,  # [NV-F], [MC16]; 32-B sectors
    dram_channels=6, dram_bytes_per_cycle=192.0, dram_latency=200,  # 384-bit: 163.9 GB/s [SPEC]; [MC16]
    shared_latency=50, mshrs_per_sm=32,
)

GT540M = GTX590.with_(
    name="GT540M",  # GF108 [SPEC]: 2 SMs x 48 cores, 1344 MHz shader clock, 128-bit DDR3 900 MHz
    n_sm=2, alu_lanes_per_scheduler=24.0, sfu_lanes_per_scheduler=4.0, dual_issue=True,  # GF104-style SM
    core_mhz=1344.0, dram_mhz=900.0, dram_channels=2, dram_bytes_per_cycle=32.0,  # 28.8 GB/s [SPEC]
    dram_latency=220,
    l2_bytes=128 * 1024, l2_banks=2,
)

GTX680 = GPUConfig(
    name="GTX680",  # GK104 [NV-K]: 8 SMX, 1006 MHz, 256-bit GDDR5 6008 MT/s
    n_sm=8, max_warps_per_sm=64, max_blocks_per_sm=16, n_schedulers=4, dual_issue=True,
    alu_lanes_per_scheduler=48.0, sfu_lanes_per_scheduler=8.0, ldst_lanes_per_scheduler=8.0,  # 192/32/32 per SMX
    registers_per_sm=65536, max_registers_per_thread=63, register_alloc_unit=256, shared_per_sm=16 * 1024,
    alu_latency=9, mul_latency=9, sfu_latency=18,  # Kepler ~9-cycle dependent issue
    core_mhz=1006.0, dram_mhz=1502.0,
    l1_bytes=48 * 1024, l1_line=128, l1_ways=6, l1_hit_latency=35, l1_caches_global=False,  # L1: local only
    ro_bytes=48 * 1024, ro_line=32, ro_ways=6, ro_hit_latency=108,  # read-only/texture path [MC16]
    l2_bytes=512 * 1024, l2_line=32, l2_ways=8, l2_banks=4, l2_hit_latency=230,  # [MC16]; 32-B sectors
    dram_channels=4, dram_bytes_per_cycle=128.0, dram_latency=120,  # 192.3 GB/s [SPEC]
    # 64 B per L2 bank and clock: Kepler's L2 moves twice Fermi's bytes per clock [NV-K, GK110 whitepaper];
    # 32 B gave 4 x 32 B x 1006 MHz = 129 GB/s, below the DRAM peak. 256 MSHRs (32-B sectors in flight per
    # SMX): with 64, Little's law (64 x 32 B over a ~310-cycle miss) capped a streaming read at 65 GB/s
    # (34% of peak, experiments/preset_bandwidth.py); 256 lets it reach the DRAM peak (no published
    # per-SMX miss-queue size was found; the real card's achievable stream is not modelled below peak).
    l2_bank_bytes_per_cycle=64.0,
    shared_latency=47, mshrs_per_sm=256,
)

H100 = GPUConfig(
    name="H100",  # H100 SXM5 [NV-H]
    n_sm=132, max_warps_per_sm=64, max_blocks_per_sm=32, n_schedulers=4,
    # One ALU unit stands for Hopper's two 16-lane datapaths: FP32 FFMA/FMUL/FADD use both (1 warp
    # instruction per cycle per partition), everything else one (FMNMX and IMAD measured at 0.5 on the
    # device machine's H100, results/h100/timing_measured.json "microbench": issue_fmin / issue_imad
    # 1.93 / 1.98 vs issue_ffma 3.35 warp instructions per SM cycle; a 1:1 FFMA+FMNMX mix 3.45). The
    # traversal programs issue 64-71% of their ALU instructions to the 16-lane datapath, so the ALU-bound
    # rate is 32 / (2 * 0.65) ~ 24 lanes per partition (docs/hardware_correlation.md).
    alu_lanes_per_scheduler=24.0, sfu_lanes_per_scheduler=4.0, ldst_lanes_per_scheduler=8.0,
    registers_per_sm=65536, max_registers_per_thread=255, register_alloc_unit=256, shared_per_sm=64 * 1024,
    alu_latency=4, mul_latency=4, sfu_latency=16, branch_latency=4,
    # measured on the device machine (results/h100/occupancy_measured.json): a dependent LDC of a kernel
    # parameter 34.0 cycles ("latency" lat_ldc, H100); a rolled loop's VIADD-FFMA-ISETP-BRA iteration 28
    # cycles with the branch taken, fitted by taken 14 (occupancy_sweep.py calibrate-branches,
    # occupancy_simulated_study_step.json "branch_calibration"), and its per-lane trip counts by divergent 20
    # (fit error 0.0002; the loop ran on the H200, the same GH100 SM)
    const_latency=34, taken_branch_latency=14, divergent_branch_latency=20,
    # WARPSYNC: the stall count nvcc writes after it in the speculative ports' step (7 cycles before the
    # vote that follows; sass_control.py decode of the device-built cubin, results/h100/sass_control.json.gz)
    warpsync_latency=7,
    core_mhz=1980.0, dram_mhz=2619.0,  # boost clock; HBM3 5120-bit: 3.35 TB/s [NV-H]
    # L1 in 32-B lines: Volta+ L1 tags 128-B lines but fills and returns 32-B sectors; a request costs its
    # scheduler's load/store unit one cycle per sector, i.e. 4 sectors (128 B) per SM cycle, as measured on the
    # device machine's H100 (timing_measured.json "microbench" l1_gather: 16-sector coalesced LDG.128 at
    # 0.18-0.28 requests, 32-sector divergent ones at 0.13-0.20 requests per SM cycle), and the SM's one
    # tag stage (l1_tag_* below) looks up a request's distinct 128-B lines, one per SM cycle. 128-B L1 lines
    # cost a cycle per line (16 sectors per cycle) and fetched whole lines, prefetching neighbouring nodes.
    l1_bytes=192 * 1024, l1_line=32, l1_ways=6, l1_hit_latency=36, ro_via_l1=True,  # see l1_tag_* below
    ro_bytes=192 * 1024, ro_line=32, ro_ways=6, ro_hit_latency=33,
    replays=False,
    # L1 tag stage: measured on the device machine's H200 (same GH100 SM) by experiments/l1_latency_bench.py
    # (results/h100/l1_latency_measured.json): with 8-32 warps per SM chasing pointers through an
    # L1-resident table, a round of W warps x k distinct 128-B lines per request took W * k cycles for every
    # k = 4..32 and 4-B or 16-B loads (one line per SM cycle, whatever the sectors or schedulers); one warp
    # alone took 39.8 + 2.28 (k - 1) cycles (1 -> 32 lines: 39.8 -> 110.5).
    l1_tag_line_bytes=128, l1_tag_cycles_per_line=1.0, l1_tag_line_spacing=2.28,
    # L1 data stage: measured on the device machine's H200 by experiments/l1_latency_bench.py measure-data
    # (results/h100/l1_data_measured_h200.json): with 64 warps per SM each chasing its own chain through
    # an L1-resident table, every active lane loading the same entry (one line, one sector), a request
    # took 0.97 / 1.90 / 4.03 SM cycles for 4- / 8- / 16-B loads with 1, 4, 8, 16 or 32 active lanes
    # alike (16-B broadcasts: 64 warps x 4.0 = 258 cycles per load where the tag stage alone gives 72). One
    # warp: a 16-B load whose lanes lie in one quarter-warp 58.7 cycles, two 60.7, four 64.6; an 8-B load in
    # one half-warp 54.6, both 56.6; the 4-B load 46.7 (one and two LOP3s more: 4 cycles each).
    l1_load_cycles_per_word=1.0, l1_vector_load_latency=4.0, l1_load_group_latency=2.0,
    # ... and one stage with the tag stage, not a pipeline of two: in l1_latency_bench.py measure-mix
    # (results/h100/l1_mix_measured_h200.json) 32 warps per SM each chase a divergent 4-B chain over k lines
    # beside a broadcast 16-B chain, and a trip costs k + 4 cycles per warp (k = 4 / 8 / 16: 8.04 / 12.04 /
    # 20.04; 8-B: k + 2), the sum of the two requests' max(lines, words), where two pipelined stages give
    # max(k + 1, 5) (5 / 9 / 17). The pipelined stage fitted ncu's L1TEX throughput better (0.030 against
    # 0.085 median absolute difference, docs/hardware_correlation.md "One L1 stage or two") but is not how
    # the L1 times these requests
    l1_data_stage_pipelined=False,
    # L2 and DRAM latencies calibrated on the device machine by experiments/h100_microbench.py, minus the
    # chase's address imad (4 cycles). L2: a chase through 128-B lines in random order, every line walked
    # once before the timed loads, took 287.1-287.8 cycles per load for every table from 256 KB to 24 MB
    # (results/h100/l2_footprint_h200.json, `--l2-footprint`, the H200's GH100 L2: the same slices and clock
    # as the H100's; 454 at 32 MB, DRAM from 64 MB). The earlier 381.7 (microbench_h100.json) timed loads
    # past the lines its warm pass touched, so some came from DRAM: the same recipe gave 375.5 and, in the
    # footprint run, 624.1 on the H200. DRAM: 665.7 per load over 256 MB (microbench_h100.json; 665.3 in
    # the footprint run), so 378 core cycles beyond the L2 round trip. L1: 39.7; streaming reads 3.06 TB/s
    l2_bytes=50 * 1024 * 1024, l2_line=32, l2_ways=16, l2_banks=50, l2_hit_latency=284,  # 50 MB, 32-B sectors
    # L2 bandwidth: ld.global.cg reads of an L2-resident 32 MB buffer reached 7.19 TB/s on the device
    # machine's H100 (timing_measured.json "microbench" l2_read_gbps_32mb; 6.79 at 16 MB); 76 B per bank
    # and L2 clock (7.52 TB/s peak) lets experiments/preset_bandwidth.py's L2-resident stream reach 7.2 TB/s.
    # (32 B per bank gave 3.17 TB/s, below the DRAM peak: memory-bound kernels looked L2-bound.)
    l2_bank_bytes_per_cycle=76.0,
    dram_channels=10, dram_bytes_per_cycle=1280.0, dram_latency=500,  # 378 core cycles beyond the L2 round trip
    # 1024 MSHRs = 32 KB of 32-B sectors in flight per SM (as many bytes as 256 128-B lines): with 256, a
    # stream of L2-resident reads was held to 5.3 TB/s by Little's law (256 x 32 B per ~380-cycle trip);
    # the device machine's H100 read 7.19 TB/s from L2 and 3.03 TB/s from DRAM (microbench)
    shared_latency=30, mshrs_per_sm=1024,
)

H200 = H100.with_(
    name="H200",  # H100's GH100 with HBM3e [NV-H200 product brief]: 141 GB, 4.8 TB/s, 60 MB L2 as reported by
    # cudaGetDeviceProperties on the device machine (62914560 B, memory clock 3201 MHz). Measured there
    # (results/h100/microbench_h200.json): L1 39.7, DRAM 640.0 cycles per chased load, 4.30 TB/s; L2 287.5
    # and DRAM 665.3 in the footprint run (l2_footprint_h200.json; the H100 preset's note), so the H100's
    # l2_hit_latency 284, and DRAM 377 core cycles beyond it (microbench_h200's 375.5 for L2 had DRAM loads in it)
    dram_mhz=3201.0, dram_bytes_per_cycle=1500.0, dram_channels=12,
    dram_latency=610,  # the measured 377 core cycles beyond L2 at the HBM3e clock
    l2_bytes=60 * 1024 * 1024, l2_banks=60,  # the H100's 76 B per bank and clock (same GH100 L2 slices; not
    # measured on the H200): 9.0 TB/s peak with 60 banks
)

PRESETS = {c.name: c for c in (GT540M, GTX590, GTX680, H100, H200)}


def preset(name: str) -> GPUConfig:
    key = {k.lower(): k for k in PRESETS}.get(name.lower())
    if key is None:
        raise ConfigError(f"unknown GPU preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[key]
