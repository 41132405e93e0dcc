"""Reference traversal: closest hits and per-ray statistics on the CPU (numba).

This module owns the ground truth every simulated traversal program is checked against. It
reads the GPU layout of `bvh.py` (`nodes`, `tri_woop`, `tri_index`) exactly as the Aila-Laine
kernels do, in float32 throughout:

- per ray: idir = 1 / (|d| > 2^-80 ? d : copysign(2^-80, d)), ooeo = o * idir;
- child box slabs: fma(lo, idir, -ooeo) (fused multiply-add as the simulator's ffma computes it),
  entry = max(max(min(lox, hix), min(loy, hiy)), max(min(loz, hiz), tmin)),
  exit = min(min(max(lox, hix), max(loy, hiy)), min(max(loz, hiz), hit_t)), hit iff exit >= entry;
- ordered depth-first traversal: both children hit -> the nearer (smaller entry; child0 on
  ties) is visited first and the other pushed;
- the Woop triangle test in the operation order given in `docs/scenes_bvh_rays.md`; a hit
  needs tmin < t < hit_t, so on exactly equal t the first triangle tested wins.

Results: t (float32, +inf on a miss), tri (index into `Scene.faces`, -1 on a miss), and per ray
the inner nodes visited, leaves visited, triangles tested and the size of the intersection
candidate set. The candidate set is the set of leaves a ray pierces between tmin and its final
hit distance t (all pierced leaves for a miss): found by a second traversal with hit_t fixed to
the final t, counting each leaf whose box passes the same box test (entry <= t), plus the leaf
holding the hit if rounding made its box entry land just above t.

An independent cross-check against Embree (`embree_closest_hits`, `compare_hits`) lives here
too, so tests and benchmarks report agreement the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .bvh import GPUBVH, NODE_WORDS, TERMINATOR_BITS

__all__ = [
    "ReferenceResult",
    "trace_reference",
    "embree_closest_hits",
    "compare_hits",
    "HitAgreement",
    "STACK_SENTINEL",
    "ray_footprint",
    "triangle_test",
]

# Box exits (clamped by the current hit distance) are scaled by 1 + 2^-17 before the
# exit >= entry test, making culling conservative against rounding: a leaf whose triangle is hit
# at t <= hit_t is not culled because its box's computed entry came out a few ulps above t. Then
# the closest hit no longer depends on the traversal order (speculative and batch kernels visit
# leaves in other orders than this reference), except for exact ties in t.
EXIT_SCALE = np.float32(1.0 + 2.0 ** -17)
# Bottom-of-stack marker, as in Aila & Laine's kernels (larger than any node index).
STACK_SENTINEL = 0x76543210
_OOEPS = np.float32(2.0**-80)
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_INF = np.float32(np.inf)
_TERMINATOR = np.uint32(TERMINATOR_BITS)
# error_model="numpy" everywhere: float division follows IEEE 754 as the simulator's frcp does
# (1/+-0 = +-inf; a ray in a triangle's plane then gets t = NaN or +-inf, not a hit), instead of
# numba's default Python semantics, which raised ZeroDivisionError on such valid rays.
# The per-node and per-triangle helpers are inlined at numba IR level (inline="always"):
# as separate calls returning tuples they made traversal 4x slower (0.86 vs 3.7 Mrays/s on
# Conference primary rays), for ~4 s more compile time on a cold cache.


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """Closest hit and traversal statistics per ray (arrays of length n_rays)."""

    t: np.ndarray  # float32, +inf on a miss
    tri: np.ndarray  # int32, index into Scene.faces, -1 on a miss
    inner_visited: np.ndarray  # int32: inner nodes whose child boxes were tested
    leaves_visited: np.ndarray  # int32: leaves whose triangles were tested
    tris_tested: np.ndarray  # int32: ray-triangle tests
    candidates: np.ndarray  # int32: intersection candidate set size (leaves)

    @property
    def n_rays(self) -> int:
        return int(self.t.shape[0])

    @property
    def hit(self) -> np.ndarray:
        return self.tri >= 0

    def summary(self) -> dict:
        n = max(self.n_rays, 1)
        return {
            "rays": self.n_rays,
            "hit_fraction": float(self.hit.sum() / n),
            "inner_visited_avg": float(self.inner_visited.mean()) if self.n_rays else 0.0,
            "leaves_visited_avg": float(self.leaves_visited.mean()) if self.n_rays else 0.0,
            "tris_tested_avg": float(self.tris_tested.mean()) if self.n_rays else 0.0,
            "candidates_avg": float(self.candidates.mean()) if self.n_rays else 0.0,
        }


@numba.njit(cache=True, inline="always", error_model="numpy")
def _safe_inverse(d):
    """1/d with near-zero components replaced by +-2^-80 (no inf, so slabs never give NaN)."""
    if abs(d) > _OOEPS:
        return _F1 / d
    return _F1 / np.float32(math.copysign(_OOEPS, d))


@numba.njit(cache=True, inline="always", error_model="numpy")
def _fma(a, b, c):
    """float32 fused multiply-add exactly as the simulator's ffma: the float64 product of two
    float32 is exact, the sum is rounded to float64 and then to float32."""
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


@numba.njit(cache=True, inline="always", error_model="numpy")
def _child_spans(nf, base, idx, idy, idz, oodx, oody, oodz, tmin, hit_t):
    """(entry0, exit0, entry1, exit1) of both child boxes of the inner node at word `base`.
    Slabs are fma(lo, idir, -o*idir), as the compiled Aila-Laine kernels compute them."""
    nx, ny, nz = -oodx, -oody, -oodz
    c0lox = _fma(nf[base + 0], idx, nx)
    c0hix = _fma(nf[base + 1], idx, nx)
    c0loy = _fma(nf[base + 2], idy, ny)
    c0hiy = _fma(nf[base + 3], idy, ny)
    c1lox = _fma(nf[base + 4], idx, nx)
    c1hix = _fma(nf[base + 5], idx, nx)
    c1loy = _fma(nf[base + 6], idy, ny)
    c1hiy = _fma(nf[base + 7], idy, ny)
    c0loz = _fma(nf[base + 8], idz, nz)
    c0hiz = _fma(nf[base + 9], idz, nz)
    c1loz = _fma(nf[base + 10], idz, nz)
    c1hiz = _fma(nf[base + 11], idz, nz)
    c0min = max(max(min(c0lox, c0hix), min(c0loy, c0hiy)), max(min(c0loz, c0hiz), tmin))
    c0max = min(min(max(c0lox, c0hix), max(c0loy, c0hiy)), min(max(c0loz, c0hiz), hit_t)) * EXIT_SCALE
    c1min = max(max(min(c1lox, c1hix), min(c1loy, c1hiy)), max(min(c1loz, c1hiz), tmin))
    c1max = min(min(max(c1lox, c1hix), max(c1loy, c1hiy)), min(max(c1loz, c1hiz), hit_t)) * EXIT_SCALE
    return c0min, c0max, c1min, c1max


@numba.njit(cache=True, inline="always", error_model="numpy")
def _woop_t(w, row, ox, oy, oz, dx, dy, dz):
    """Distance to the plane of the triangle at `row` (inf/NaN when the ray is parallel):
    Oz = w.w - o.w (three fmas), Dz = d.w (a multiply and two fmas), t = Oz * (1 / Dz)."""
    oz_ = _fma(-oz, w[row, 2], _fma(-oy, w[row, 1], _fma(-ox, w[row, 0], w[row, 3])))
    dz_ = _fma(dz, w[row, 2], _fma(dy, w[row, 1], dx * w[row, 0]))
    inv_dz = _F1 / dz_
    return oz_ * inv_dz


@numba.njit(cache=True, inline="always", error_model="numpy")
def _woop_coord(w, row, ox, oy, oz, dx, dy, dz, t):
    """Barycentric coordinate (u for row k+1, v for row k+2) of the hit at distance t:
    fma(t, D, O) with O = w.w + o.w and D = d.w, each as a chain of fmas."""
    o_ = _fma(oz, w[row, 2], _fma(oy, w[row, 1], _fma(ox, w[row, 0], w[row, 3])))
    d_ = _fma(dz, w[row, 2], _fma(dy, w[row, 1], dx * w[row, 0]))
    return _fma(t, d_, o_)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _triangle_hit(w, row, ox, oy, oz, dx, dy, dz, tmin, hit_t):
    """(t, hit) of the triangle at `row`: hit when tmin < t < hit_t and the barycentrics pass."""
    t = _woop_t(w, row, ox, oy, oz, dx, dy, dz)
    if t > tmin and t < hit_t:
        u = _woop_coord(w, row + 1, ox, oy, oz, dx, dy, dz, t)
        if u >= _F0:
            v = _woop_coord(w, row + 2, ox, oy, oz, dx, dy, dz, t)
            if v >= _F0 and u + v <= _F1:
                return t, True
    return t, False


@numba.njit(cache=True, inline="always", error_model="numpy")
def _intersect_leaf(w, wbits, k, ox, oy, oz, dx, dy, dz, tmin, hit_t, hit_row):
    """Test the triangles of the leaf at row k. Returns (hit_t, hit_row, n_tested)."""
    row = k
    n_tested = 0
    while wbits[row, 0] != _TERMINATOR:
        n_tested += 1
        t, hit = _triangle_hit(w, row, ox, oy, oz, dx, dy, dz, tmin, hit_t)
        if hit:
            hit_t = t
            hit_row = row
        row += 3
    return hit_t, hit_row, n_tested


@numba.njit(cache=True, error_model="numpy")
def _test_rows(w, rows, ray):
    """The reference's triangle test of `ray` against each Woop row in `rows`, as
    `_intersect_leaf` does it with no earlier hit: per row (t, hit 1/0)."""
    out = np.zeros((len(rows), 2), np.float64)
    for j in range(len(rows)):
        t, hit = _triangle_hit(w, rows[j], ray[0], ray[1], ray[2], ray[4], ray[5], ray[6], ray[3], ray[7])
        out[j, 0] = t
        out[j, 1] = 1.0 if hit else 0.0
    return out


def triangle_test(bvh: GPUBVH, ray: np.ndarray, tri: int) -> list:
    """What the reference's float32 triangle test gives for `ray` (one 8-float record) and scene
    triangle `tri` wherever the BVH stores it: a list of (t as float32, hit?) per copy. A kernel
    hit on `tri` that the reference did not report must have exactly one of these t values."""
    rows = np.flatnonzero(bvh.tri_index == tri).astype(np.int64)  # a triangle's first row holds its index
    res = _test_rows(bvh.tri_woop, rows, np.ascontiguousarray(ray, np.float32))
    return [(np.float32(t), bool(h)) for t, h in res]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _ray_setup(ray):
    """(ox, oy, oz, tmin, dx, dy, dz, tmax, idx, idy, idz, oodx, oody, oodz) in float32."""
    ox, oy, oz, tmin = ray[0], ray[1], ray[2], ray[3]
    dx, dy, dz, tmax = ray[4], ray[5], ray[6], ray[7]
    idx, idy, idz = _safe_inverse(dx), _safe_inverse(dy), _safe_inverse(dz)
    return ox, oy, oz, tmin, dx, dy, dz, tmax, idx, idy, idz, ox * idx, oy * idy, oz * idz


@numba.njit(cache=True, inline="always", error_model="numpy")
def _inner_step(nu, nf, node, idx, idy, idz, oodx, oody, oodz, tmin, hit_t, stack, sp):
    """Test both child boxes of inner `node`; returns the next node and stack pointer.

    Both hit: go to the nearer child (child0 on ties), push the other. One hit: go there.
    None: pop (the sentinel at stack[0] ends the traversal)."""
    base = node * NODE_WORDS
    c0min, c0max, c1min, c1max = _child_spans(nf, base, idx, idy, idz, oodx, oody, oodz,
                                              tmin, hit_t)
    hit0, hit1 = c0max >= c0min, c1max >= c1min
    child0, child1 = np.int32(nu[base + 12]), np.int32(nu[base + 13])
    if hit0 and hit1:
        if c1min < c0min:
            child0, child1 = child1, child0
        stack[sp + 1] = child1
        return child0, sp + 1
    if hit0:
        return child0, sp
    if hit1:
        return child1, sp
    return stack[sp], sp - 1


@numba.njit(cache=True, error_model="numpy")
def _closest_hit(nu, nf, w, wbits, ray, stack):
    """Closest-hit traversal. Returns (hit_t, hit_row, hit_leaf, inner, leaves, tris);
    hit_row is the first tri_woop row of the hit triangle, hit_leaf its leaf's row (-1: miss)."""
    ox, oy, oz, tmin, dx, dy, dz, hit_t, idx, idy, idz, oodx, oody, oodz = _ray_setup(ray)
    hit_row, hit_leaf = -1, -1
    n_inner, n_leaves, n_tris = 0, 0, 0
    stack[0] = STACK_SENTINEL
    sp, node = 0, 0
    while node != STACK_SENTINEL:
        if node >= 0:
            n_inner += 1
            node, sp = _inner_step(nu, nf, node, idx, idy, idz, oodx, oody, oodz, tmin, hit_t,
                                   stack, sp)
            continue
        k = ~node
        n_leaves += 1
        new_t, hit_row, tested = _intersect_leaf(w, wbits, k, ox, oy, oz, dx, dy, dz, tmin,
                                                 hit_t, hit_row)
        if new_t < hit_t:
            hit_leaf = k
        hit_t = new_t
        n_tris += tested
        node, sp = stack[sp], sp - 1
    return hit_t, hit_row, hit_leaf, n_inner, n_leaves, n_tris


@numba.njit(cache=True, error_model="numpy")
def _candidate_count(nu, nf, ray, stack, hit_t, hit_leaf):
    """Leaves whose box the ray pierces with entry <= hit_t (fixed), plus the hit leaf if
    rounding put its entry just above hit_t."""
    _, _, _, tmin, _, _, _, _, idx, idy, idz, oodx, oody, oodz = _ray_setup(ray)
    n_leaves = 0
    seen_hit_leaf = hit_leaf < 0
    stack[0] = STACK_SENTINEL
    sp, node = 0, 0
    while node != STACK_SENTINEL:
        if node >= 0:
            node, sp = _inner_step(nu, nf, node, idx, idy, idz, oodx, oody, oodz, tmin, hit_t,
                                   stack, sp)
            continue
        n_leaves += 1
        seen_hit_leaf = seen_hit_leaf or ~node == hit_leaf
        node, sp = stack[sp], sp - 1
    return n_leaves if seen_hit_leaf else n_leaves + 1


@numba.njit(cache=True, error_model="numpy")
def _trace_all(nu, nf, w, wbits, tri_index, rays, stack_size, with_candidates):
    n = rays.shape[0]
    t_out = np.full(n, _INF, np.float32)
    tri_out = np.full(n, -1, np.int32)
    inner = np.zeros(n, np.int32)
    leaves = np.zeros(n, np.int32)
    tris = np.zeros(n, np.int32)
    cands = np.zeros(n, np.int32)
    stack = np.empty(stack_size, np.int32)
    for r in range(n):
        hit_t, hit_row, hit_leaf, inner[r], leaves[r], tris[r] = _closest_hit(
            nu, nf, w, wbits, rays[r], stack)
        if hit_row >= 0:
            t_out[r] = hit_t
            tri_out[r] = tri_index[hit_row]
        if with_candidates:
            # a miss keeps hit_t = tmax: every leaf pierced within [tmin, tmax] counts
            cands[r] = _candidate_count(nu, nf, rays[r], stack, hit_t, hit_leaf)
    return t_out, tri_out, inner, leaves, tris, cands


def trace_reference(bvh: GPUBVH, rays: np.ndarray, candidates: bool = True) -> ReferenceResult:
    """Closest hit and statistics for each ray (N, 8) float32 (see `rays.py` for the layout).

    `candidates=False` skips the second (candidate set) traversal; `candidates` is then 0.
    """
    from .rays import validate_rays

    rays = validate_rays(rays)
    w = np.ascontiguousarray(bvh.tri_woop, dtype=np.float32)
    nodes = np.ascontiguousarray(bvh.nodes, dtype=np.uint32)
    # max_depth pushes at most (one per level) plus the sentinel
    stack_size = bvh.max_depth + 2
    t, tri, inner, leaves, tris, cands = _trace_all(
        nodes, nodes.view(np.float32), w, w.view(np.uint32),
        np.ascontiguousarray(bvh.tri_index, dtype=np.int32), rays, stack_size, candidates)
    return ReferenceResult(t, tri, inner, leaves, tris, cands)


# ---------------------------------------------------------------------------------------------
# Footprint: which cache lines of the BVH a ray set reads (what no cache can avoid fetching once)
# ---------------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _mark(mark, line, stamp, counts, k):
    """First touch of `line` at all: counts[k] += 1; first touch by this group: counts[k+2] += 1."""
    if mark[line] == 0:
        counts[k] += 1
    if mark[line] != stamp:
        mark[line] = stamp
        counts[k + 2] += 1


@numba.njit(cache=True)
def _footprint_all(nu, nf, w, wbits, rays, stack, line_bytes, group, node_mark, tri_mark, counts):
    """The closest-hit traversal of `_closest_hit`, marking the lines of every node whose child
    boxes are tested and of every Woop row of the leaves tested (3 rows per triangle and the
    terminator). counts: distinct node lines, distinct triangle lines, and both summed over the
    groups of `group` consecutive rays (a line counts once per group)."""
    for r in range(rays.shape[0]):
        stamp = r // group + 1
        ox, oy, oz, tmin, dx, dy, dz, hit_t, idx, idy, idz, oodx, oody, oodz = _ray_setup(rays[r])
        hit_row = -1
        stack[0] = STACK_SENTINEL
        sp, node = 0, 0
        while node != STACK_SENTINEL:
            if node >= 0:
                for line in range(node * NODE_WORDS * 4 // line_bytes,
                                  ((node + 1) * NODE_WORDS * 4 - 1) // line_bytes + 1):
                    _mark(node_mark, line, stamp, counts, 0)
                node, sp = _inner_step(nu, nf, node, idx, idy, idz, oodx, oody, oodz, tmin, hit_t,
                                       stack, sp)
                continue
            row = ~node
            while wbits[row, 0] != _TERMINATOR:
                for q in range(row, row + 3):
                    _mark(tri_mark, q * 16 // line_bytes, stamp, counts, 1)
                row += 3
            _mark(tri_mark, row * 16 // line_bytes, stamp, counts, 1)
            hit_t, hit_row, _ = _intersect_leaf(w, wbits, ~node, ox, oy, oz, dx, dy, dz, tmin,
                                                hit_t, hit_row)
            node, sp = stack[sp], sp - 1


def ray_footprint(bvh: GPUBVH, rays: np.ndarray, line_bytes: int = 128, group: int = 32) -> dict:
    """The BVH data the closest-hit traversal of `rays` reads, in cache lines of `line_bytes`.

    Lines of `nodes` holding an inner node whose child boxes are tested, and lines of `tri_woop`
    holding a row of a tested leaf (all 3 rows of each of its triangles and the terminator: an
    upper bound on what a kernel loads, which may skip rows 2-3 of a triangle the ray misses).
    Returns distinct lines over all rays (`node_lines`, `tri_lines`: the compulsory misses of
    any cache with that line size) and summed over groups of `group` consecutive rays
    (`node_lines_per_group_sum`, `tri_lines_per_group_sum`: with group = 32, what the warps read
    if nothing is shared between warps), plus the rays, groups and line size.
    """
    from .rays import validate_rays

    if line_bytes < 16 or line_bytes & (line_bytes - 1):
        raise ValueError(f"line_bytes must be a power of two >= 16, got {line_bytes}")
    if group < 1:
        raise ValueError(f"group must be >= 1, got {group}")
    rays = validate_rays(rays)
    w = np.ascontiguousarray(bvh.tri_woop, dtype=np.float32)
    nodes = np.ascontiguousarray(bvh.nodes, dtype=np.uint32)
    node_mark = np.zeros(nodes.nbytes // line_bytes + 1, np.int64)
    tri_mark = np.zeros(w.nbytes // line_bytes + 1, np.int64)
    counts = np.zeros(4, np.int64)
    _footprint_all(nodes, nodes.view(np.float32), w, w.view(np.uint32), rays,
                   np.empty(bvh.max_depth + 2, np.int32), line_bytes, group, node_mark, tri_mark,
                   counts)
    return {"rays": int(len(rays)), "groups": int(-(-len(rays) // group)), "line_bytes": line_bytes,
            "node_lines": int(counts[0]), "tri_lines": int(counts[1]),
            "node_lines_per_group_sum": int(counts[2]), "tri_lines_per_group_sum": int(counts[3])}


# ---------------------------------------------------------------------------------------------
# Independent cross-check: Embree (through embreex), on the scene's own float32 triangles.
# ---------------------------------------------------------------------------------------------


def embree_closest_hits(scene, rays: np.ndarray):
    """Closest hits of `rays` by Embree on `scene.triangles()`: (t float32, tri int32).

    Misses give t = +inf, tri = -1. Embree's ray starts at tnear = 0, so rays must have
    tmin = 0 (all generated rays do); tmax is passed as tfar.
    """
    try:
        from embreex import mesh_construction, rtcore_scene
    except ImportError as exc:  # embreex is a test dependency only
        raise ImportError("embree_closest_hits needs the 'embreex' package") from exc
    from .rays import validate_rays

    rays = validate_rays(rays)
    if np.any(rays[:, 3] != 0):
        raise ValueError("embree_closest_hits supports only rays with tmin = 0")
    embree_scene = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(embree_scene, np.ascontiguousarray(scene.vertices),
                                   np.ascontiguousarray(scene.faces))
    tfar = np.where(np.isfinite(rays[:, 7]), rays[:, 7], np.float32(1e37)).astype(np.float32)
    out = embree_scene.run(np.ascontiguousarray(rays[:, 0:3]), np.ascontiguousarray(rays[:, 4:7]),
                           dists=tfar, output=1)
    tri = out["primID"].astype(np.int32)
    t = np.where(tri >= 0, out["tfar"], np.inf).astype(np.float32)
    return t, tri


@dataclass(frozen=True)
class HitAgreement:
    """How two closest-hit results agree, ray by ray.

    A ray agrees when both miss, when both hit the same triangle, or when both hit different
    triangles at a distance equal within `rtol` (a tie: shared edges, duplicated or coplanar
    overlapping faces)."""

    n_rays: int
    both_miss: int
    same_triangle: int
    tie: int
    hit_vs_miss: int  # exactly one of the two hit
    different_hit: int  # both hit, different triangles, different distances
    mismatch_rays: np.ndarray  # indices of disagreeing rays

    @property
    def agreeing(self) -> int:
        return self.both_miss + self.same_triangle + self.tie

    @property
    def fraction(self) -> float:
        return self.agreeing / self.n_rays if self.n_rays else 1.0

    def as_dict(self) -> dict:
        return {
            "rays": self.n_rays, "agree_fraction": self.fraction, "both_miss": self.both_miss,
            "same_triangle": self.same_triangle, "tie": self.tie,
            "hit_vs_miss": self.hit_vs_miss, "different_hit": self.different_hit,
        }


def compare_hits(t_a, tri_a, t_b, tri_b, rtol: float = 1e-4) -> HitAgreement:
    """Ray-by-ray agreement of two closest-hit results (see `HitAgreement`)."""
    t_a, t_b = np.asarray(t_a, np.float64), np.asarray(t_b, np.float64)
    tri_a, tri_b = np.asarray(tri_a), np.asarray(tri_b)
    hit_a, hit_b = tri_a >= 0, tri_b >= 0
    both_miss = ~hit_a & ~hit_b
    both_hit = hit_a & hit_b
    same = both_hit & (tri_a == tri_b)
    with np.errstate(invalid="ignore"):
        close_t = np.abs(t_a - t_b) <= rtol * np.maximum(np.abs(t_a), np.abs(t_b))
    tie = both_hit & ~same & close_t
    agree = both_miss | same | tie
    return HitAgreement(
        n_rays=len(t_a), both_miss=int(both_miss.sum()), same_triangle=int(same.sum()),
        tie=int(tie.sum()), hit_vs_miss=int((hit_a != hit_b).sum()),
        different_hit=int((both_hit & ~same & ~close_t).sum()),
        mismatch_rays=np.flatnonzero(~agree),
    )
