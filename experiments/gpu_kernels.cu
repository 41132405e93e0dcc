// CUDA C ports of the traversal programs of traversal_programs/depth_first.py and batch.py, for
// the hardware correlation of experiments/gpu_timing_correlation.py. Same BVH layout (64-B inner
// nodes, Woop triangles with a -0.0f terminator word), same ray records (two float4), same
// arithmetic (fma slab test, 1 + 2^-17 exit scaling, fma Woop test) and child order as the
// simulated kernels and the reference traversal, so hits match the reference bit for bit.
//
// Every kernel exists twice: NAME (for timing and Nsight Compute) and NAME_count, which adds
// per-warp active-lane counters: the first active lane of every inner-node step and every
// ray-triangle test adds __popc(__activemask()) (as experiments/gpu_simt_correlation.py did for
// while-while); counters[0..3] = steps, step lanes, tests, test lanes.
//
// Depth-first kernels (one thread per ray unless persistent, block 64):
//   while_while, if_if, speculative_1..3 (postpone buffer), persistent (global ray counter),
//   dynamic_fetch_warp / _25 / _50 / _75 (persistent + speculative_1, refill below a threshold).
// Batch tracing: batch_collect (leaf collection), batch_compact, batch_intersect, and the
// persistent leaf collection batch_collect_fetch{0,8,16} (refill per warp / below 25% / 50%);
// the host loop lives in the Python driver.
#define SENTINEL 0x76543210
#define TERMINATOR ((int)0x80000000)

struct Ray {
    float ox, oy, oz, tmin, dx, dy, dz, hit_t;
    float idx, idy, idz, nx, ny, nz;  // 1/d and -(o/d) for the slab test
    int hit_row, node, sp;            // sp: word index of the stack top
};

struct Counters {  // per-thread tallies, flushed with four atomics at exit
    unsigned long long steps, step_lanes, tests, test_lanes;
};

template <bool COUNT>
__device__ __forceinline__ void count_lanes(unsigned long long& events, unsigned long long& lanes)
{
    if (COUNT) {
        unsigned m = __activemask();
        if ((threadIdx.x & 31) == __ffs(m) - 1) { events++; lanes += __popc(m); }
    }
}

template <bool COUNT>
__device__ __forceinline__ void flush(const Counters& c, unsigned long long* counters)
{
    if (COUNT) {
        if (c.steps) { atomicAdd(&counters[0], c.steps); atomicAdd(&counters[1], c.step_lanes); }
        if (c.tests) { atomicAdd(&counters[2], c.tests); atomicAdd(&counters[3], c.test_lanes); }
    }
}

// Traversal stacks: per-thread local array (depth-first kernels) or a global array that keeps the
// stack between batch-tracing launches (word j of ray k at stacks[j * n_rays + k], coalesced).
struct LocalStack {
    int s[64];
    __device__ __forceinline__ void push(int& sp, int v) { s[++sp] = v; }
    __device__ __forceinline__ int pop(int& sp) { return s[sp--]; }
};
struct GlobalStack {
    int* col;
    int stride;
    __device__ __forceinline__ void push(int& sp, int v) { col[(size_t)(++sp) * stride] = v; }
    __device__ __forceinline__ int pop(int& sp) { int v = col[(size_t)sp * stride]; sp--; return v; }
};

__device__ __forceinline__ float safe_inverse(float d)
{
    const float ooeps = 8.271806125530277e-25f;  // 2^-80
    return 1.0f / (fabsf(d) > ooeps ? d : copysignf(ooeps, d));
}

__device__ __forceinline__ void load_ray(Ray& r, const float4* __restrict__ rays, int i, bool boxes)
{
    const float4 o = rays[2 * i], d = rays[2 * i + 1];
    r.ox = o.x; r.oy = o.y; r.oz = o.z; r.tmin = o.w;
    r.dx = d.x; r.dy = d.y; r.dz = d.z; r.hit_t = d.w;
    if (boxes) {
        r.idx = safe_inverse(d.x); r.idy = safe_inverse(d.y); r.idz = safe_inverse(d.z);
        r.nx = -(o.x * r.idx); r.ny = -(o.y * r.idy); r.nz = -(o.z * r.idz);
    }
}

template <class Stack>
__device__ __forceinline__ void inner_step(Ray& r, const float4* __restrict__ nodes, Stack& st)
{
    const float exit_scale = 1.0000076293945312f;  // 1 + 2^-17, as reference.EXIT_SCALE
    const float4 n0 = nodes[4 * r.node + 0], n1 = nodes[4 * r.node + 1], n2 = nodes[4 * r.node + 2];
    const int2 ch = *(const int2*)&nodes[4 * r.node + 3];
    float a = __fmaf_rn(n0.x, r.idx, r.nx), b = __fmaf_rn(n0.y, r.idx, r.nx);
    float c = __fmaf_rn(n0.z, r.idy, r.ny), e = __fmaf_rn(n0.w, r.idy, r.ny);
    float f = __fmaf_rn(n2.x, r.idz, r.nz), g = __fmaf_rn(n2.y, r.idz, r.nz);
    const float c0min = fmaxf(fmaxf(fminf(a, b), fminf(c, e)), fmaxf(fminf(f, g), r.tmin));
    const float c0max = fminf(fminf(fmaxf(a, b), fmaxf(c, e)), fminf(fmaxf(f, g), r.hit_t)) * exit_scale;
    a = __fmaf_rn(n1.x, r.idx, r.nx); b = __fmaf_rn(n1.y, r.idx, r.nx);
    c = __fmaf_rn(n1.z, r.idy, r.ny); e = __fmaf_rn(n1.w, r.idy, r.ny);
    f = __fmaf_rn(n2.z, r.idz, r.nz); g = __fmaf_rn(n2.w, r.idz, r.nz);
    const float c1min = fmaxf(fmaxf(fminf(a, b), fminf(c, e)), fmaxf(fminf(f, g), r.tmin));
    const float c1max = fminf(fminf(fmaxf(a, b), fmaxf(c, e)), fminf(fmaxf(f, g), r.hit_t)) * exit_scale;
    const bool t0 = c0max >= c0min, t1 = c1max >= c1min;
    if (!t0 && !t1) {
        r.node = st.pop(r.sp);
    } else {
        const bool first1 = (t0 && t1 && c1min < c0min) || !t0;
        r.node = first1 ? ch.y : ch.x;
        if (t0 && t1) st.push(r.sp, first1 ? ch.x : ch.y);
    }
}

// Test every triangle of leaf `leaf` (= ~first row) until the -0.0f terminator.
template <bool COUNT>
__device__ __forceinline__ void intersect_leaf(Ray& r, int leaf, const float4* __restrict__ tris, Counters& cnt)
{
    for (int row = ~leaf;; row += 3) {
        const float4 w0 = tris[row];
        if (__float_as_int(w0.x) == TERMINATOR) break;
        count_lanes<COUNT>(cnt.tests, cnt.test_lanes);
        const float oz = __fmaf_rn(-r.oz, w0.z, __fmaf_rn(-r.oy, w0.y, __fmaf_rn(-r.ox, w0.x, w0.w)));
        const float dz = __fmaf_rn(r.dz, w0.z, __fmaf_rn(r.dy, w0.y, r.dx * w0.x));
        const float t = oz * (1.0f / dz);
        if (t > r.tmin && t < r.hit_t) {
            const float4 w1 = tris[row + 1];
            const float ox = __fmaf_rn(r.oz, w1.z, __fmaf_rn(r.oy, w1.y, __fmaf_rn(r.ox, w1.x, w1.w)));
            const float dx = __fmaf_rn(r.dz, w1.z, __fmaf_rn(r.dy, w1.y, r.dx * w1.x));
            const float u = __fmaf_rn(t, dx, ox);
            if (u >= 0.0f) {
                const float4 w2 = tris[row + 2];
                const float oy = __fmaf_rn(r.oz, w2.z, __fmaf_rn(r.oy, w2.y, __fmaf_rn(r.ox, w2.x, w2.w)));
                const float dy = __fmaf_rn(r.dz, w2.z, __fmaf_rn(r.dy, w2.y, r.dx * w2.x));
                const float v = __fmaf_rn(t, dy, oy);
                if (v >= 0.0f && u + v <= 1.0f) { r.hit_t = t; r.hit_row = row; }
            }
        }
    }
}

// Speculative traversal: a leaf goes into the first free postpone slot (>= 0 = free; slots hold
// a prefix of leaves), then the next node is popped.
template <int P>
__device__ __forceinline__ void park(int (&slot)[P], int node)
{
    if (slot[0] >= 0) { slot[0] = node; return; }
    if constexpr (P > 1) { if (slot[1] >= 0) { slot[1] = node; return; } }
    if constexpr (P > 2) { if (slot[2] >= 0) { slot[2] = node; return; } }
}

// The traversal loop of one ray (depth_first._traverse): IFIF = if-if, P > 0 = speculative with P
// postpone slots, TH > 0 = leave the loop after a leaf round when fewer than TH lanes are active.
// `lanes`: the warp's lanes that enter (the speculative loop reconverges them; unused otherwise).
template <bool IFIF, int P, int TH, bool COUNT>
__device__ __forceinline__ void traverse(Ray& r, const float4* __restrict__ nodes, const float4* __restrict__ tris,
                                         LocalStack& st, int (&slot)[P > 0 ? P : 1], Counters& cnt, unsigned lanes)
{
    if constexpr (IFIF) {
        while (r.node != SENTINEL) {
            if ((unsigned)r.node < (unsigned)SENTINEL) {
                count_lanes<COUNT>(cnt.steps, cnt.step_lanes);
                inner_step(r, nodes, st);
            }
            if (r.node < 0) {
                const int leaf = r.node;
                r.node = st.pop(r.sp);
                intersect_leaf<COUNT>(r, leaf, tris, cnt);
            }
        }
    } else if constexpr (P > 0) {
    // Speculative: the lanes reconverge where the simulator's IPDOM stack reconverges them (after
    // the inner loop, after the leaf rounds, at the outer loop's head). Without the __syncwarp
    // calls, Volta+ independent thread scheduling lets the lanes that leave the inner loop first
    // run their leaf rounds alone: 2.2-4.9x the simulated test instructions at a quarter of their
    // SIMT efficiency (ncu source counters, results/h100/sass_profile.json), while the _count
    // variants, whose counters constrain the compiler, grouped the lanes as the simulator does.
    unsigned live = lanes;
    __syncwarp(live);  // persistent kernels: the lanes that refilled rejoin the others first
    for (;;) {
        live = __ballot_sync(live, r.node != SENTINEL);
        if (r.node == SENTINEL) break;
        while ((unsigned)r.node < (unsigned)SENTINEL) {
            count_lanes<COUNT>(cnt.steps, cnt.step_lanes);
            inner_step(r, nodes, st);
            if (r.node < 0 && slot[P - 1] >= 0) { park<P>(slot, r.node); r.node = st.pop(r.sp); }
            if (!__any_sync(__activemask(), slot[0] >= 0)) break;
        }
        __syncwarp(live);
        while (slot[0] < 0) {
            intersect_leaf<COUNT>(r, slot[0], tris, cnt);
#pragma unroll
            for (int k = 0; k < P - 1; k++) slot[k] = slot[k + 1];
            slot[P - 1] = 0;
            if (r.node < 0) { park<P>(slot, r.node); r.node = st.pop(r.sp); }
        }
        __syncwarp(live);
        if constexpr (TH > 0) {
            if (__popc(live) < TH) break;
        }
    }
    } else {  // while-while (P = 0; the fetch threshold comes only with postpone slots)
    static_assert(TH == 0, "a fetch threshold needs the speculative loop");
    while (r.node != SENTINEL) {
        while ((unsigned)r.node < (unsigned)SENTINEL) {
            count_lanes<COUNT>(cnt.steps, cnt.step_lanes);
            inner_step(r, nodes, st);
        }
        while (r.node < 0) {
            const int leaf = r.node;
            r.node = st.pop(r.sp);
            intersect_leaf<COUNT>(r, leaf, tris, cnt);
        }
    }
    }
}

__device__ __forceinline__ void store_result(const Ray& r, int ray, const int* __restrict__ tri_index, int2* results)
{
    results[ray] = make_int2(__float_as_int(r.hit_t), r.hit_row >= 0 ? tri_index[r.hit_row] : -1);
}

template <int P>
__device__ __forceinline__ void start_ray(Ray& r, const float4* __restrict__ rays, int ray, LocalStack& st, int (&slot)[P])
{
    load_ray(r, rays, ray, true);
    r.hit_row = -1;
    r.node = 0;
    r.sp = 0;
    st.s[0] = SENTINEL;
#pragma unroll
    for (int k = 0; k < P; k++) slot[k] = 0;
}

// Reserve one slot per lane where cond holds with one atomic per warp (ballot, popc, rank).
__device__ __forceinline__ int warp_append(bool cond, int* counter, unsigned act = __activemask())
{
    const unsigned mask = __ballot_sync(act, cond);
    const int rank = __popc(mask & ((1u << (threadIdx.x & 31)) - 1u));
    int base = 0;
    if (cond && rank == 0) base = atomicAdd(counter, __popc(mask));
    base = __shfl_sync(act, base, __ffs(mask) - 1);
    return base + rank;
}

template <bool IFIF, int P, bool PERSISTENT, int TH, bool COUNT>
__device__ __forceinline__ void depth_first(const float4* __restrict__ rays, const float4* __restrict__ nodes,
    const float4* __restrict__ tris, const int* __restrict__ tri_index, int2* results, int n_rays, int* ray_counter,
    unsigned long long* counters)
{
    Ray r;
    LocalStack st;
    int slot[P > 0 ? P : 1];
    Counters cnt = {0, 0, 0, 0};
    if constexpr (!PERSISTENT) {
        const int ray = blockIdx.x * blockDim.x + threadIdx.x;
        if (ray >= n_rays) return;
        start_ray(r, rays, ray, st, slot);
        traverse<IFIF, P, TH, COUNT>(r, nodes, tris, st, slot, cnt, __activemask());
        store_result(r, ray, tri_index, results);
        flush<COUNT>(cnt, counters);
        return;
    }
    // persistent threads: warps take rays from a global counter; lanes whose ray terminated
    // refill while the others keep their stacks (dynamic fetch, TH > 0)
    int ray = -1;
    r.node = SENTINEL;
    // speculative: the lanes still running, kept explicitly (the simulator's loop body is straight-line
    // code under guards, so its lanes enter each traversal together)
    unsigned lanes = __activemask();
    for (;;) {
        const bool done = r.node == SENTINEL;
        if (done && ray >= 0) store_result(r, ray, tri_index, results);
        if constexpr (P > 0) {
            const int next = warp_append(done, ray_counter, lanes);
            if (done) ray = next;
            const bool finished = done && ray >= n_rays;
            lanes = __ballot_sync(lanes, !finished);
            if (finished) { flush<COUNT>(cnt, counters); return; }
            if (done) start_ray(r, rays, ray, st, slot);
        } else {
            const int next = warp_append(done, ray_counter);
            if (done) {
                ray = next;
                if (ray >= n_rays) { flush<COUNT>(cnt, counters); return; }
                start_ray(r, rays, ray, st, slot);
            }
        }
        traverse<IFIF, P, TH, COUNT>(r, nodes, tris, st, slot, cnt, lanes);
    }
}

#define DF_KERNEL(NAME, IFIF, P, PERSISTENT, TH)                                                                   \
    extern "C" __global__ void __launch_bounds__(64) NAME(const float4* __restrict__ rays,                          \
        const float4* __restrict__ nodes, const float4* __restrict__ tris, const int* __restrict__ tri_index,        \
        int2* results, int n_rays, int* ray_counter, unsigned long long* counters)                                  \
    { depth_first<IFIF, P, PERSISTENT, TH, false>(rays, nodes, tris, tri_index, results, n_rays, ray_counter, counters); } \
    extern "C" __global__ void __launch_bounds__(64) NAME##_count(const float4* __restrict__ rays,                  \
        const float4* __restrict__ nodes, const float4* __restrict__ tris, const int* __restrict__ tri_index,        \
        int2* results, int n_rays, int* ray_counter, unsigned long long* counters)                                  \
    { depth_first<IFIF, P, PERSISTENT, TH, true>(rays, nodes, tris, tri_index, results, n_rays, ray_counter, counters); }

DF_KERNEL(while_while, false, 0, false, 0)
DF_KERNEL(if_if, true, 0, false, 0)
DF_KERNEL(speculative_1, false, 1, false, 0)
DF_KERNEL(speculative_2, false, 2, false, 0)
DF_KERNEL(speculative_3, false, 3, false, 0)
DF_KERNEL(persistent, false, 0, true, 0)
DF_KERNEL(dynamic_fetch_warp, false, 1, true, 0)
DF_KERNEL(dynamic_fetch_25, false, 1, true, 8)
DF_KERNEL(dynamic_fetch_50, false, 1, true, 16)
DF_KERNEL(dynamic_fetch_75, false, 1, true, 24)

// ---- batch tracing --------------------------------------------------------------------------------------
// state per ray (int4): node, stack pointer (word index), hit t (float bits), hit row

// Traverse, appending reached leaves to the slice `cand`, until the BVH is exhausted or `limit`
// leaves are collected; TH > 0: the warp leaves early when fewer than TH lanes still collect (unless
// the warp found the active list used up: `drained`). As batch.py's _collect_loop: one loop of inner
// steps, each followed by the appends of the leaves it reached, so no lane waits at a leaf for the
// others; the fetch check runs after every step.
__device__ __forceinline__ void append_leaves(Ray& r, GlobalStack& st, int* cand, int& count, int limit)
{
    while (r.node < 0 && count < limit) {
        cand[count] = r.node;
        count++;
        r.node = st.pop(r.sp);
    }
}

template <int TH, bool COUNT>
__device__ __forceinline__ void collect_loop(Ray& r, const float4* __restrict__ nodes, GlobalStack& st, int* cand,
                                             int& count, int limit, bool drained, Counters& cnt)
{
    append_leaves(r, st, cand, count, limit);  // a leaf this ray stopped at in the last pass (its slice was full)
    while ((unsigned)r.node < (unsigned)SENTINEL && count < limit) {
        count_lanes<COUNT>(cnt.steps, cnt.step_lanes);
        inner_step(r, nodes, st);
        append_leaves(r, st, cand, count, limit);
        if constexpr (TH > 0) {
            if (__popc(__activemask()) < TH && !drained) break;
        }
    }
}

__device__ __forceinline__ void load_state(Ray& r, const int4* state, int ray)
{
    const int4 s = state[ray];
    r.node = s.x; r.sp = s.y; r.hit_t = __int_as_float(s.z); r.hit_row = s.w;
}

template <bool COUNT>
__device__ __forceinline__ void batch_collect_body(const float4* __restrict__ rays, const float4* __restrict__ nodes,
    int4* state, int* stacks, int n_rays, const int* active, int n_active, int* cand, int slice, int limit,
    int* cand_count, unsigned long long* counters)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n_active) return;
    const int ray = active[i];
    Ray r;
    Counters cnt = {0, 0, 0, 0};
    load_ray(r, rays, ray, true);
    load_state(r, state, ray);
    GlobalStack st{stacks + ray, n_rays};
    int count = 0;
    collect_loop<0, COUNT>(r, nodes, st, cand + (size_t)i * slice, count, limit, false, cnt);
    *(int2*)&state[ray] = make_int2(r.node, r.sp);
    cand_count[i] = count;
    flush<COUNT>(cnt, counters);
}

template <int TH, bool COUNT>
__device__ __forceinline__ void batch_collect_fetch_body(const float4* __restrict__ rays,
    const float4* __restrict__ nodes, int4* state, int* stacks, int n_rays, const int* active, int n_active,
    int* cand, int slice, int limit, int* cand_count, int* slot_counter, unsigned long long* counters)
{
    Ray r;
    Counters cnt = {0, 0, 0, 0};
    GlobalStack st{stacks, n_rays};
    int slot = -1, count = 0, ray = 0;
    bool drained = false;  // this warp found the active list used up: no more refills
    int* c = cand;
    r.node = SENTINEL;
    for (;;) {
        const bool fin = r.node == SENTINEL || count >= limit;
        if (fin && slot >= 0) {
            *(int2*)&state[ray] = make_int2(r.node, r.sp);
            cand_count[slot] = count;
        }
        const int next = warp_append(fin, slot_counter);
        if (fin) slot = next;
        const bool none_left = fin && slot >= n_active;
        if (__ballot_sync(__activemask(), none_left)) drained = true;
        if (fin) {
            if (none_left) { flush<COUNT>(cnt, counters); return; }
            ray = active[slot];
            c = cand + (size_t)slot * slice;
            load_ray(r, rays, ray, true);
            load_state(r, state, ray);
            st.col = stacks + ray;
            count = 0;
        }
        collect_loop<TH, COUNT>(r, nodes, st, c, count, limit, drained, cnt);
    }
}

template <bool COUNT>
__device__ __forceinline__ void batch_intersect_body(const float4* __restrict__ rays, const float4* __restrict__ tris,
    int4* state, const int* task_ray, const int* task_slot, int n_tasks, const int* cand, int slice,
    const int* cand_count, unsigned long long* counters)
{
    const int t = blockIdx.x * blockDim.x + threadIdx.x;
    if (t >= n_tasks) return;
    const int ray = task_ray[t], slot = task_slot[t];
    Ray r;
    Counters cnt = {0, 0, 0, 0};
    load_ray(r, rays, ray, false);
    load_state(r, state, ray);
    const int n = cand_count[slot];
    const int* c = cand + (size_t)slot * slice;
    for (int k = 0; k < n; k++) intersect_leaf<COUNT>(r, c[k], tris, cnt);
    *(int2*)&state[ray].z = make_int2(__float_as_int(r.hit_t), r.hit_row);
    flush<COUNT>(cnt, counters);
}

#define COLLECT_ARGS const float4* __restrict__ rays, const float4* __restrict__ nodes, int4* state, int* stacks, \
    int n_rays, const int* active, int n_active, int* cand, int slice, int limit, int* cand_count
#define INTERSECT_ARGS const float4* __restrict__ rays, const float4* __restrict__ tris, int4* state, \
    const int* task_ray, const int* task_slot, int n_tasks, const int* cand, int slice, const int* cand_count

extern "C" __global__ void __launch_bounds__(64) batch_collect(COLLECT_ARGS, int* unused, unsigned long long* counters)
{ batch_collect_body<false>(rays, nodes, state, stacks, n_rays, active, n_active, cand, slice, limit, cand_count, counters); }
extern "C" __global__ void __launch_bounds__(64) batch_collect_count(COLLECT_ARGS, int* unused, unsigned long long* counters)
{ batch_collect_body<true>(rays, nodes, state, stacks, n_rays, active, n_active, cand, slice, limit, cand_count, counters); }

#define COLLECT_FETCH(TH)                                                                                            \
    extern "C" __global__ void __launch_bounds__(64) batch_collect_fetch##TH(COLLECT_ARGS, int* slot_counter,        \
        unsigned long long* counters)                                                                                \
    { batch_collect_fetch_body<TH, false>(rays, nodes, state, stacks, n_rays, active, n_active, cand, slice, limit,   \
                                          cand_count, slot_counter, counters); }                                     \
    extern "C" __global__ void __launch_bounds__(64) batch_collect_fetch##TH##_count(COLLECT_ARGS, int* slot_counter, \
        unsigned long long* counters)                                                                                \
    { batch_collect_fetch_body<TH, true>(rays, nodes, state, stacks, n_rays, active, n_active, cand, slice, limit,    \
                                         cand_count, slot_counter, counters); }
COLLECT_FETCH(0)
COLLECT_FETCH(8)
COLLECT_FETCH(16)

extern "C" __global__ void __launch_bounds__(64) batch_compact(const int4* state, const int* active, int n_active,
    const int* cand_count, int* next_active, int* task_ray, int* task_slot, int* counters)
{
    const int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n_active) return;
    const int ray = active[i];
    const int node = state[ray].x;
    const int count = cand_count[i];
    const bool alive = node != SENTINEL;
    const int slot = warp_append(alive, &counters[0]);
    if (alive) next_active[slot] = ray;
    const bool has = count > 0;
    const int task = warp_append(has, &counters[1]);
    if (has) { task_ray[task] = ray; task_slot[task] = i; }
}

extern "C" __global__ void __launch_bounds__(64) batch_intersect(INTERSECT_ARGS, unsigned long long* counters)
{ batch_intersect_body<false>(rays, tris, state, task_ray, task_slot, n_tasks, cand, slice, cand_count, counters); }
extern "C" __global__ void __launch_bounds__(64) batch_intersect_count(INTERSECT_ARGS, unsigned long long* counters)
{ batch_intersect_body<true>(rays, tris, state, task_ray, task_slot, n_tasks, cand, slice, cand_count, counters); }

// ---- microbenchmarks of the bandwidths the presets model ----------------------------------------------------
// Read `n` uint4 with a grid-stride loop (L2 bandwidth when the buffer fits in L2 and is read
// repeatedly, DRAM bandwidth when it does not); ld.global.cg bypasses L1.
extern "C" __global__ void stream_read_cg(const uint4* __restrict__ a, size_t n, int reps, unsigned int* sink)
{
    unsigned acc = 0;
    for (int r = 0; r < reps; r++) {
        for (size_t i = blockIdx.x * (size_t)blockDim.x + threadIdx.x; i < n; i += (size_t)gridDim.x * blockDim.x) {
            uint4 v;
            asm volatile("ld.global.cg.v4.u32 {%0,%1,%2,%3}, [%4];" : "=r"(v.x), "=r"(v.y), "=r"(v.z), "=r"(v.w) : "l"(a + i));
            acc ^= v.x ^ v.y ^ v.z ^ v.w;
        }
    }
    if (acc == 0x12345678u) sink[0] = acc;
}
extern "C" __global__ void stream_copy(const uint4* __restrict__ a, uint4* __restrict__ b, size_t n)
{
    for (size_t i = blockIdx.x * (size_t)blockDim.x + threadIdx.x; i < n; i += (size_t)gridDim.x * blockDim.x) b[i] = a[i];
}

// Issue throughput of one instruction kind: 8 independent chains per thread, `iters` rounds; one
// wave of resident blocks; thread 0 of each block writes the block's clock64 span, so warp
// instructions per SM cycle = warps per SM * 8 * iters / span (independent of the clock rate).
#define ISSUE_BENCH(NAME, PTX)                                                                                   \
    extern "C" __global__ void NAME(int iters, long long* spans, unsigned* sink)                              \
    {                                                                                                          \
        unsigned x0 = threadIdx.x, x1 = x0 + 1, x2 = x0 + 2, x3 = x0 + 3, x4 = x0 + 4, x5 = x0 + 5, x6 = x0 + 6, \
                 x7 = x0 + 7, k = 0x3f800001u;                                                                  \
        __syncthreads();                                                                                       \
        long long t0 = clock64();                                                                              \
        for (int i = 0; i < iters; i++) {                                                                      \
            asm volatile(PTX : "+r"(x0) : "r"(k)); asm volatile(PTX : "+r"(x1) : "r"(k));                      \
            asm volatile(PTX : "+r"(x2) : "r"(k)); asm volatile(PTX : "+r"(x3) : "r"(k));                      \
            asm volatile(PTX : "+r"(x4) : "r"(k)); asm volatile(PTX : "+r"(x5) : "r"(k));                      \
            asm volatile(PTX : "+r"(x6) : "r"(k)); asm volatile(PTX : "+r"(x7) : "r"(k));                      \
        }                                                                                                      \
        __syncthreads();                                                                                       \
        long long t1 = clock64();                                                                              \
        if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;                                                     \
        if ((x0 ^ x1 ^ x2 ^ x3 ^ x4 ^ x5 ^ x6 ^ x7) == 0x12345u) sink[0] = 1;                                  \
    }
ISSUE_BENCH(issue_ffma, "fma.rn.f32 %0, %0, %1, %1;")
ISSUE_BENCH(issue_fmin, "min.f32 %0, %0, %1;")
ISSUE_BENCH(issue_imad, "mad.lo.u32 %0, %0, %1, %1;")
ISSUE_BENCH(issue_iadd, "add.u32 %0, %0, %1;")
ISSUE_BENCH(issue_lop, "xor.b32 %0, %0, %1;")
ISSUE_BENCH(issue_fsetp_sel, "{ .reg .pred p; setp.lt.f32 p, %0, %1; selp.b32 %0, %1, %0, p; }")
ISSUE_BENCH(issue_ffma_fmin, "{ fma.rn.f32 %0, %0, %1, %1; min.f32 %0, %0, %1; }")

// L1 gather throughput: each thread loads float4 (ld.global.nc.v4) from a table that fits L1,
// 4 independent loads per round; `spread` 1 = lanes read consecutive 16 B (4 sectors per 128 B),
// 8 = every lane its own 128-B line (32 sectors per request).
extern "C" __global__ void l1_gather(const float4* __restrict__ table, int mask, int spread, int iters,
                                     long long* spans, unsigned* sink)
{
    const int lane = threadIdx.x & 31, warp = (blockIdx.x * blockDim.x + threadIdx.x) >> 5;
    int i0 = (warp * 97 + lane * spread) & mask, i1 = (i0 + 8 * 32 * spread) & mask, i2 = (i0 + 16 * 32 * spread) & mask,
        i3 = (i0 + 24 * 32 * spread) & mask;
    unsigned acc = 0;
    __syncthreads();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        float4 a = table[i0], b = table[i1], c = table[i2], d = table[i3];
        acc ^= __float_as_uint(a.x) ^ __float_as_uint(b.y) ^ __float_as_uint(c.z) ^ __float_as_uint(d.w);
        const int step = 32 * spread + (acc & 1);  // data-dependent: the loads cannot be hoisted
        i0 = (i0 + step) & mask; i1 = (i1 + step) & mask; i2 = (i2 + step) & mask; i3 = (i3 + step) & mask;
    }
    __syncthreads();
    long long t1 = clock64();
    if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;
    if (acc == 0x12345u) sink[0] = acc;
}

// ---- dependent-issue latency (one warp, one chain: each op waits for the one before) ----------------------
#define LAT_BENCH(NAME, PTX)                                                                                     \
    extern "C" __global__ void NAME(int iters, long long* spans, unsigned* sink)                              \
    {                                                                                                          \
        unsigned x = threadIdx.x + 0x3f800000u, k = 0x3f800001u;                                               \
        __syncwarp();                                                                                          \
        long long t0 = clock64();                                                                              \
        for (int i = 0; i < iters; i++) {                                                                      \
            asm volatile(PTX : "+r"(x) : "r"(k)); asm volatile(PTX : "+r"(x) : "r"(k));                        \
            asm volatile(PTX : "+r"(x) : "r"(k)); asm volatile(PTX : "+r"(x) : "r"(k));                        \
            asm volatile(PTX : "+r"(x) : "r"(k)); asm volatile(PTX : "+r"(x) : "r"(k));                        \
            asm volatile(PTX : "+r"(x) : "r"(k)); asm volatile(PTX : "+r"(x) : "r"(k));                        \
        }                                                                                                      \
        long long t1 = clock64();                                                                              \
        if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;                                                     \
        if (x == 0x12345u) sink[0] = 1;                                                                        \
    }
LAT_BENCH(lat_ffma, "fma.rn.f32 %0, %0, %1, %1;")
LAT_BENCH(lat_fmin, "min.f32 %0, %0, %1;")
LAT_BENCH(lat_fmin_fmax, "{ min.f32 %0, %0, %1; max.f32 %0, %0, %1; }")
LAT_BENCH(lat_imad, "mad.lo.u32 %0, %0, %1, %1;")
LAT_BENCH(lat_fsetp_sel, "{ .reg .pred p; setp.lt.f32 p, %0, %1; selp.b32 %0, %1, %0, p; }")
LAT_BENCH(lat_rcp, "rcp.approx.ftz.f32 %0, %0;")

// local-memory pointer chase (LDL hits in L1): the traversal stacks' path
extern "C" __global__ void lat_ldl(int iters, long long* spans, unsigned* sink)
{
    volatile int s[64];
    for (int i = 0; i < 64; i++) s[i] = (i * 37 + 11 + threadIdx.x) & 63;
    int j = threadIdx.x & 63;
    for (int i = 0; i < 64; i++) j = s[j];  // warm
    __syncwarp();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        j = s[j]; j = s[j]; j = s[j]; j = s[j]; j = s[j]; j = s[j]; j = s[j]; j = s[j];
    }
    long long t1 = clock64();
    if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;
    if (j == 0x12345) sink[0] = 1;
}

// a loop whose trip count (1-8) each lane draws from its own LCG (uniform = 1: all lanes draw the same):
// the inner loop diverges and reconverges once per outer iteration (one warp; clock64 span); `base` adds to
// every trip count, so that two bases separate the inner iteration's cost from the outer one's.
// lat_loop lets nvcc unroll the inner loop; lat_loop_rolled keeps it rolled (FFMA, IADD, ISETP and
// the taken back-edge BRA per iteration), the instruction stream of its simulated twin
#define LAT_LOOP(NAME, PRAGMA)                                                                                   \
    extern "C" __global__ void NAME(int iters, int uniform, long long* spans, float* sink, int base)           \
    {                                                                                                          \
        unsigned x = uniform ? 12345u : 12345u + threadIdx.x * 2654435761u;                                    \
        float f = 1.0f + threadIdx.x;                                                                          \
        __syncwarp();                                                                                          \
        long long t0 = clock64();                                                                              \
        for (int i = 0; i < iters; i++) {                                                                      \
            x = x * 1664525u + 1013904223u;                                                                    \
            const int n = (int)(x >> 29) + 1 + base;                                                           \
            PRAGMA                                                                                             \
            for (int j = 0; j < n; j++) f = __fmaf_rn(f, 0.999f, 0.5f);                                        \
        }                                                                                                      \
        long long t1 = clock64();                                                                              \
        if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;                                                     \
        sink[threadIdx.x] = f;                                                                                 \
    }
LAT_LOOP(lat_loop, )
LAT_LOOP(lat_loop_rolled, _Pragma("unroll 1"))

// dependent loads through the read-only path as the traversal's node fetches issue them (LDG.E.128 /
// LDG.E.CONSTANT), every lane on the same address (a coherent warp: one sector broadcast)
extern "C" __global__ void lat_ldg128(const int4* __restrict__ table, int iters, long long* spans, unsigned* sink)
{
    int j = 0;
    for (int i = 0; i < 8 * iters; i++) j = __ldg(&table[j]).x;  // warm L1: each launch starts it cold
    __syncwarp();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        j = __ldg(&table[j]).x; j = __ldg(&table[j]).x; j = __ldg(&table[j]).x; j = __ldg(&table[j]).x;
        j = __ldg(&table[j]).x; j = __ldg(&table[j]).x; j = __ldg(&table[j]).x; j = __ldg(&table[j]).x;
    }
    long long t1 = clock64();
    if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;
    if (j == 0x12345) sink[0] = 1;
}
extern "C" __global__ void lat_ldg32(const int* __restrict__ table, int iters, long long* spans, unsigned* sink)
{
    int j = 0;
    for (int i = 0; i < 8 * iters; i++) j = __ldg(&table[j]);  // warm L1: each launch starts it cold
    __syncwarp();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        j = __ldg(&table[j]); j = __ldg(&table[j]); j = __ldg(&table[j]); j = __ldg(&table[j]);
        j = __ldg(&table[j]); j = __ldg(&table[j]); j = __ldg(&table[j]); j = __ldg(&table[j]);
    }
    long long t1 = clock64();
    if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;
    if (j == 0x12345) sink[0] = 1;
}

// constant-bank loads (LDC), the kernels' in-loop reloads of their pointer parameters: a dependent chase
// through a __constant__ table, every lane on the same index, after an untimed pass
__constant__ int c_chase[256];
extern "C" __global__ void lat_ldc(int iters, long long* spans, unsigned* sink)
{
    int j = 0;
    for (int i = 0; i < 8 * iters; i++) j = c_chase[j];
    __syncwarp();
    long long t0 = clock64();
    for (int i = 0; i < iters; i++) {
        j = c_chase[j]; j = c_chase[j]; j = c_chase[j]; j = c_chase[j];
        j = c_chase[j]; j = c_chase[j]; j = c_chase[j]; j = c_chase[j];
    }
    long long t1 = clock64();
    if (threadIdx.x == 0) spans[blockIdx.x] = t1 - t0;
    if (j == 0x12345) sink[0] = 1;
}
