"""KernelStats: the engine's counters turned into data (dataclass -> JSON) and derived metrics
with Nsight Compute / nvprof names beside ours (docs/metrics.md). Printers only read stats."""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass, field

from . import engine as E
from . import memory as M

COUNTER_NAMES = ("warp_insts", "thread_insts", "pred_on_thread_insts", "issue_slots", "replays", "mem_requests",
                 "mem_transactions", "mem_sectors", "shared_replays", "load_requests", "store_requests",
                 "atomic_requests", "branches", "divergent_branches", "shared_requests")
WARP_STATE_NAMES = ("selected", "not_selected", "scoreboard", "memory", "barrier", "unit_busy", "mshr", "replay")
SCHED_STATE_NAMES = ("issued", "not_selected", "scoreboard", "memory", "barrier", "unit_busy", "mshr", "replay", "idle")
MEM_COUNTER_NAMES = ("l1_accesses", "l1_hits", "l1_misses", "ro_accesses", "ro_hits", "ro_misses", "l2_accesses",
                     "l2_hits", "l2_misses", "l2_writebacks", "dram_read_bytes", "dram_write_bytes",
                     "mshr_stall_events", "atomics", "atomic_conflicts", "shared_requests", "shared_bank_conflicts",
                     "l1_writebacks", "l1_evict_on_write", "hits_on_inflight_lines", "l1_tag_lookups",
                     "l1_data_wavefronts")
MEM_FCOUNTER_NAMES = ("dram_busy_cycles", "l2_busy_cycles", "mshr_wait_cycles", "l1_tag_wait_cycles",
                      "l1_stage_busy_cycles", "l1_data_busy_cycles", "l1_data_wait_cycles", "sched_load_delay_cycles")
assert len(COUNTER_NAMES) == E.N_COUNTERS and len(WARP_STATE_NAMES) == E.N_WARP_STATES
assert len(SCHED_STATE_NAMES) == E.N_SCHED_STATES and len(MEM_COUNTER_NAMES) == M.N_MEM_COUNTERS


# Metrics that only the timing model produces. A functional-only launch (every instruction one
# cycle, no caches, DRAM or replays) has none of them: `metrics()` leaves them out and says
# mode "functional", so that no printer or record shows a figure that was not simulated.
TIMING_ONLY_METRICS = ("cycles", "time_s", "issue_slots", "replays", "replay_overhead", "ipc", "achieved_occupancy",
                       "l1_hit_rate", "ro_hit_rate", "l2_hit_rate", "dram_bytes", "dram_utilization",
                       "sectors_per_request")


def _ratio(a, b):
    return float(a) / float(b) if b else 0.0


@dataclass
class KernelStats:
    kernel: str
    gpu: str
    timing: bool
    grid: int
    block: int
    cycles: int
    core_mhz: float
    regions: list[str]
    counters: dict  # region -> {counter: value}
    active_lane_histogram: dict  # region -> list of 33 counts
    warp_states: dict  # region -> {state: warp-cycles}
    scheduler_states: dict  # state -> scheduler-cycles
    memory: dict  # memory counters
    occupancy: dict
    config: dict
    engine: dict = field(default_factory=dict)  # steps, skipped cycles, dual issues, wall time
    per_warp: dict | None = None  # {"warp_insts": [...], "active_lanes": [...]} by global warp id (not in JSON)
    per_pc: dict | None = None  # {"warp_insts", "thread_insts", "warp_cycles"}: arrays per instruction (not in JSON)

    # -- aggregates ---------------------------------------------------------------------------------------
    def total(self, counter: str) -> int:
        return int(sum(c[counter] for c in self.counters.values()))

    def region_total(self, region: str, counter: str) -> int:
        return int(self.counters.get(region, {}).get(counter, 0))

    # -- derived metrics -----------------------------------------------------------------------------------
    def simt_efficiency(self, region: str | None = None) -> float:
        """Active-lane sum / (32 x warp instructions), for a region or the whole kernel."""
        if region is None:
            return _ratio(self.total("thread_insts"), 32 * self.total("warp_insts"))
        return _ratio(self.region_total(region, "thread_insts"), 32 * self.region_total(region, "warp_insts"))

    @property
    def warp_execution_efficiency(self) -> float:
        return self.simt_efficiency(None)

    @property
    def replay_overhead(self) -> float:
        return _ratio(self.total("replays"), self.total("warp_insts"))

    @property
    def time_s(self) -> float:
        return self.cycles / (self.core_mhz * 1e6)

    @property
    def ipc(self) -> float:
        return _ratio(self.total("warp_insts"), self.cycles)

    def hit_rate(self, level: str) -> float:
        return _ratio(self.memory[f"{level}_hits"], self.memory[f"{level}_accesses"])

    @property
    def dram_bytes(self) -> int:
        return int(self.memory["dram_read_bytes"] + self.memory["dram_write_bytes"])

    @property
    def dram_utilization(self) -> float:
        """Achieved DRAM bandwidth / peak, over the kernel's duration."""
        d = self.config
        peak_bytes_per_s = d["dram_bytes_per_cycle"] * d["dram_mhz"] * 1e6
        return _ratio(self.dram_bytes / self.time_s if self.cycles else 0.0, peak_bytes_per_s)

    @property
    def achieved_occupancy(self) -> float:
        return _ratio(self.engine.get("resident_warp_cycles", 0),
                      self.cycles * self.config["n_sm"] * self.config["max_warps_per_sm"])

    def sectors_per_request(self, region: str | None = None) -> float:
        """Sectors per global/local/read-only request (mem_requests excludes shared memory)."""
        if region is None:
            return _ratio(self.total("mem_sectors"), self.total("mem_requests"))
        return _ratio(self.region_total(region, "mem_sectors"), self.region_total(region, "mem_requests"))

    @property
    def mode(self) -> str:
        return "timing" if self.timing else "functional"

    def metrics(self) -> dict:
        """Derived metrics; a functional-only launch has no TIMING_ONLY_METRICS."""
        m = {
            "mode": self.mode,
            "cycles": self.cycles,
            "time_s": self.time_s,
            "warp_insts": self.total("warp_insts"),
            "thread_insts": self.total("thread_insts"),
            "issue_slots": self.total("issue_slots"),
            "replays": self.total("replays"),
            "replay_overhead": self.replay_overhead,
            "warp_execution_efficiency": self.warp_execution_efficiency,
            "ipc": self.ipc,
            "achieved_occupancy": self.achieved_occupancy,
            "theoretical_occupancy": self.occupancy.get("theoretical_occupancy", 0.0),
            "l1_hit_rate": self.hit_rate("l1"),
            "ro_hit_rate": self.hit_rate("ro"),
            "l2_hit_rate": self.hit_rate("l2"),
            "dram_bytes": self.dram_bytes,
            "dram_utilization": self.dram_utilization,
            "sectors_per_request": self.sectors_per_request(),
        }
        for r in self.regions:
            if self.region_total(r, "warp_insts"):
                m[f"simt_efficiency.{r}"] = self.simt_efficiency(r)
        if not self.timing:
            for k in TIMING_ONLY_METRICS:
                del m[k]
        return m

    # -- serialization -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("per_warp")
        d.pop("per_pc")
        d["metrics"] = self.metrics()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "KernelStats":
        d = dict(d)
        d.pop("metrics", None)
        return cls(**d)

    @classmethod
    def from_arrays(cls, *, kernel, gpu, timing, grid, block, cycles, core_mhz, regions, ctr, hist, stall,
                    sched_stall, mem_ctr, mem_fctr, gctr, occupancy, config, wall_s, warp_ctr=None, pc_ctr=None):
        counters = {r: {n: int(ctr[i, j]) for j, n in enumerate(COUNTER_NAMES)} for i, r in enumerate(regions)}
        hists = {r: [int(x) for x in hist[i]] for i, r in enumerate(regions)}
        states = {r: {n: int(stall[i, j]) for j, n in enumerate(WARP_STATE_NAMES)} for i, r in enumerate(regions)}
        sched = {n: int(sched_stall[j]) for j, n in enumerate(SCHED_STATE_NAMES)}
        memory = {n: int(mem_ctr[j]) for j, n in enumerate(MEM_COUNTER_NAMES)}
        memory.update({n: float(mem_fctr[j]) for j, n in enumerate(MEM_FCOUNTER_NAMES)})
        eng = {"steps": int(gctr[E.G_STEPS]), "skipped_cycles": int(gctr[E.G_SKIPPED_CYCLES]),
               "dual_issues": int(gctr[E.G_DUAL_ISSUES]), "resident_warp_cycles": int(gctr[E.G_RESIDENT_WARP_CYCLES]),
               "last_issue_cycle": int(gctr[E.G_LAST_ISSUE]), "wall_s": float(wall_s)}
        per_warp = None
        if warp_ctr is not None:
            per_warp = {"warp_insts": warp_ctr[:, 0].copy(), "active_lanes": warp_ctr[:, 1].copy()}
        per_pc = None
        if pc_ctr is not None:
            per_pc = {"warp_insts": pc_ctr[:, 0].copy(), "thread_insts": pc_ctr[:, 1].copy(),
                      "warp_cycles": pc_ctr[:, 2].copy()}
        return cls(kernel=kernel, gpu=gpu, timing=timing, grid=grid, block=block, cycles=int(cycles),
                   core_mhz=core_mhz, regions=list(regions), counters=counters, active_lane_histogram=hists,
                   warp_states=states, scheduler_states=sched, memory=memory, occupancy=occupancy, config=config,
                   engine=eng, per_warp=per_warp, per_pc=per_pc)

    def architectural(self) -> dict:
        """What must not depend on timing: executed instructions and lanes per region."""
        keys = ("warp_insts", "thread_insts", "pred_on_thread_insts", "mem_requests", "branches",
                "divergent_branches", "load_requests", "store_requests", "atomic_requests")
        return {r: {k: c[k] for k in keys} for r, c in self.counters.items()}


def combine(stats_list: list[KernelStats], name: str) -> dict:
    """Sum a sequence of launches (multi-kernel programs) into one metrics dict."""
    out = {"kernel": name, "launches": len(stats_list), "cycles": sum(s.cycles for s in stats_list),
           "time_s": sum(s.time_s for s in stats_list)}
    for key in ("warp_insts", "thread_insts", "issue_slots", "replays"):
        out[key] = sum(s.total(key) for s in stats_list)
    out["warp_execution_efficiency"] = _ratio(out["thread_insts"], 32 * out["warp_insts"])
    return out


def _umask() -> int:
    mask = os.umask(0o022)  # reading the umask means setting it; put it back at once
    os.umask(mask)
    return mask


def write_json_atomic(path: str, data: dict) -> None:
    """Write JSON so that a reader never sees a half-written file (interrupted sweeps resume)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a record is as readable as a plot
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def format_table(stats: KernelStats) -> str:
    """Readable plain-text report of one launch."""
    m = stats.metrics()
    if stats.timing:
        lines = [f"kernel {stats.kernel} on {stats.gpu} (timing), grid {stats.grid} x block {stats.block}",
                 f"  cycles {stats.cycles:,}   time {stats.time_s * 1e3:.4f} ms   IPC {m['ipc']:.3f}   "
                 f"occupancy {m['achieved_occupancy']:.2f} achieved / {m['theoretical_occupancy']:.2f} theoretical",
                 f"  warp insts {m['warp_insts']:,}   issue slots {m['issue_slots']:,}   replays {m['replays']:,} "
                 f"(overhead {m['replay_overhead']:.3f})"]
    else:
        lines = [f"kernel {stats.kernel} on {stats.gpu} (functional only: no timing model, so no cycles, replays, "
                 f"cache or DRAM figures), grid {stats.grid} x block {stats.block}",
                 f"  warp insts {m['warp_insts']:,}   thread insts {m['thread_insts']:,}   "
                 f"occupancy {m['theoretical_occupancy']:.2f} theoretical"]
    lines.append(f"  SIMT efficiency: kernel {m['warp_execution_efficiency']:.3f}")
    lines[-1] += "".join(f"   {r} {stats.simt_efficiency(r):.3f}" for r in stats.regions
                         if stats.region_total(r, "warp_insts"))
    if stats.timing:
        lines.append(f"  L1 hit {m['l1_hit_rate']:.3f}   RO hit {m['ro_hit_rate']:.3f}   L2 hit {m['l2_hit_rate']:.3f}"
                     f"   DRAM {m['dram_bytes'] / 1e6:.2f} MB, utilization {m['dram_utilization']:.3f}"
                     f"   sectors/request {m['sectors_per_request']:.2f}")
        total = sum(stats.scheduler_states.values()) or 1
        lines.append("  scheduler cycles: " + "  ".join(f"{k} {v / total:.2f}" for k, v in stats.scheduler_states.items()
                                                      if v))
    return "\n".join(lines)
