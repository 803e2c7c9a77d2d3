// Gaussian pair sum of the Renyi quadratic entropy.
// The host prepends: REAL (double), REALV and VW (its vector type and width), WG (work-group
// size), ITEMS (pairs per work-item).
// Points: p (3 per point), cov (upper triangle xx xy xz yy yz zz per point), scan (index of the
// point's scan). Pairs whose scans are fewer than min_gap apart are skipped.
// Sums are exact (see to_fixed), so the result is the same bits on every run, for any number of
// threads and for any order of the terms: a kept grid, a new one and a pair list agree.

#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define TWO_PI_CUBED 248.05021344239853

#define CAT(a, b) a##b
#define XCAT(a, b) CAT(a, b)

// exp(x) for x <= 0 (arguments below -700 are clamped there; the grid kernels' masked lanes can
// hold anything). Cody-Waite reduction x = n ln2 + f with |f| <= ln2 / 2, and the degree-11
// Taylor polynomial by Estrin's scheme: at most 9e-15 relative from std::exp over [-700, 0],
// and 1.3x the pair throughput of the built-in exp on PoCL, which also handles overflow, NaN
// and subnormals that these arguments never need (bench/RESULTS.md). One body for the scalar
// and the vector type (T, its integer type IT and their reinterpreting casts).
#define DEFINE_EXP_NONPOSITIVE(NAME, T, IT, AS_T, AS_IT)                                       \
  inline T NAME(T x) {                                                                          \
    x = max(x, (T)-700.0);                                                                      \
    /* Adding 1.5 * 2^52 rounds x / ln2 to the integer n, which lands in the low mantissa. */ \
    const T shifter = 6755399441055744.0;                                                       \
    const T t = x * 1.4426950408889634 + shifter;                                               \
    const T n = t - shifter;                                                                    \
    const T f = (x - n * 6.93147180369123816490e-01) - n * 1.90821492927058770002e-10;         \
    const T f2 = f * f, f4 = f2 * f2, f8 = f4 * f4;                                             \
    const T q = ((1.0 + f) + f2 * (0.5 + f * (1.0 / 6.0))) +                                    \
                f4 * (((1.0 / 24.0) + f * (1.0 / 120.0)) +                                      \
                      f2 * ((1.0 / 720.0) + f * (1.0 / 5040.0))) +                              \
                f8 * (((1.0 / 40320.0) + f * (1.0 / 362880.0)) +                                \
                      f2 * ((1.0 / 3628800.0) + f * (1.0 / 39916800.0)));                       \
    return q * AS_T((AS_IT(t) - AS_IT(shifter) + 1023) << 52);                                  \
  }
DEFINE_EXP_NONPOSITIVE(exp_nonpositive, REAL, long, as_double, as_long)
DEFINE_EXP_NONPOSITIVE(exp_nonpositive_v, REALV, XCAT(long, VW), XCAT(as_double, VW),
                       XCAT(as_long, VW))

// The kernels' Gaussians are in units of the isotropic peak N(0; s2 I), the largest value any
// pair can have (every S is at least s2 I), so each term lies in [0, 1]; the host multiplies the
// sums by that peak once.
// N(d; S) / N(0; s2 I) for S = (xx xy xz; xy yy yz; xz yz zz), s2_cubed = s2^3, with the inverse
// from the adjugate. One body for the scalar type and the vector types of the grid kernels (T, of
// scalar type S).
#define DEFINE_GAUSSIAN_OF_S(NAME, T, S, EXP)                                             \
  inline T NAME(T dx, T dy, T dz, T xx, T xy, T xz, T yy, T yz, T zz, const S s2_cubed) { \
    const T c_xx = yy * zz - yz * yz, c_xy = xz * yz - xy * zz, c_xz = xy * yz - xz * yy; \
    const T c_yy = xx * zz - xz * xz, c_yz = xy * xz - xx * yz, c_zz = xx * yy - xy * xy; \
    const T det = xx * c_xx + xy * c_xy + xz * c_xz;                                      \
    const T quad = dx * (c_xx * dx + c_xy * dy + c_xz * dz) +                             \
                   dy * (c_xy * dx + c_yy * dy + c_yz * dz) +                             \
                   dz * (c_xz * dx + c_yz * dy + c_zz * dz);                              \
    return EXP((S)-0.5 * quad / det) * sqrt(s2_cubed / det);                              \
  }
DEFINE_GAUSSIAN_OF_S(gaussian_of_s, REAL, REAL, exp_nonpositive)
DEFINE_GAUSSIAN_OF_S(gaussian_of_s_v, REALV, REAL, exp_nonpositive_v)

// N(d; S) / N(0; s2 I), S = A + B + s2 I (A, B: upper triangles xx xy xz yy yz zz).
inline REAL gaussian(REAL dx, REAL dy, REAL dz, __global const REAL* A, __global const REAL* B,
                     REAL s2) {
  return gaussian_of_s(dx, dy, dz, A[0] + B[0] + s2, A[1] + B[1], A[2] + B[2], A[3] + B[3] + s2,
                       A[4] + B[4], A[5] + B[5] + s2, s2 * s2 * s2);
}

// Exact sums. Every term (a Gaussian in peak units, a taper weight: both in [0, 1]) is rounded
// once to a multiple of 2^-FIX_BITS and added as an integer, so no sum depends on the order of
// its terms; the host adds the work-groups' integers. A point's sum stays below 2^59 while it has
// fewer than MAX_PARTNERS partners, so a work-item's sum of VW points stays below 2^63; the
// kernels flag a point with more.
#define FIX_BITS 40
#define FIX_ONE 1099511627776.0
#define MAX_PARTNERS (1u << 19)
#define ULONGV XCAT(ulong, VW)

// Adding 2^52 rounds v 2^40 (in [0, 2^41)) to an integer in the low mantissa bits, so the bits
// of the sum are that integer plus those of 2^52 (FIX_BIAS). One vector add, where PoCL's
// convert_ulong8_rte halved the pair throughput; the grid kernels add the biased bits and take
// the biases off once per point (modulo 2^64, exact while the true sum fits).
#define FIX_SHIFTER 4503599627370496.0
#define FIX_BIAS 0x4330000000000000UL
inline ulong to_fixed(const REAL v) { return as_ulong(v * FIX_ONE + FIX_SHIFTER) - FIX_BIAS; }
inline ULONGV to_fixed_biased_v(const REALV v) {
  return XCAT(as_ulong, VW)(v * FIX_ONE + FIX_SHIFTER);
}

inline uint scan_gap(const uint a, const uint b) { return a > b ? a - b : b - a; }

// Fixed-shape tree reduction in local memory of exact sums (each below 2^63), a pair count and
// a count of flagged points, deterministic for a given WG. The sums are reduced as 32-bit halves,
// which cannot overflow within a group. Group g writes fixed[4g .. 4g + 3] (sum high, sum low,
// weight high, weight low) and counts[2g], counts[2g + 1] (pairs, flagged points).
inline void reduce_group(__local ulong* halves, __local uint* counts, const ulong sum,
                         const ulong weight, const uint count, const uint flagged,
                         __global ulong* partial_fixed, __global uint* partial_counts) {
  const uint lid = get_local_id(0);
  halves[4 * lid] = sum >> 32;
  halves[4 * lid + 1] = sum & 0xffffffffUL;
  halves[4 * lid + 2] = weight >> 32;
  halves[4 * lid + 3] = weight & 0xffffffffUL;
  counts[2 * lid] = count;
  counts[2 * lid + 1] = flagged;
  barrier(CLK_LOCAL_MEM_FENCE);
  for (uint stride = WG / 2; stride > 0; stride >>= 1) {
    if (lid < stride) {
      for (int k = 0; k < 4; ++k) halves[4 * lid + k] += halves[4 * (lid + stride) + k];
      counts[2 * lid] += counts[2 * (lid + stride)];
      counts[2 * lid + 1] += counts[2 * (lid + stride) + 1];
    }
    barrier(CLK_LOCAL_MEM_FENCE);
  }
  if (lid == 0) {
    const uint g = get_group_id(0);
    for (int k = 0; k < 4; ++k) partial_fixed[4 * g + k] = halves[k];
    partial_counts[2 * g] = counts[0];
    partial_counts[2 * g + 1] = counts[1];
  }
}

// A point's mean from its exact sums (weighted Gaussians S, weights W, both in FIX_BITS units)
// and the partner floor F in those units: *mean is S / (W + F) and *used W / (W + F), in FIX_BITS
// units (with F = 0: the mean, and 1), both 0 without a partner.
inline void point_mean(const ulong sum, const ulong weight, const REAL floor, ulong* mean,
                       ulong* used) {
  *mean = 0;
  *used = 0;
  if (weight > 0) {
    const REAL floored = (REAL)weight + floor;
    *mean = to_fixed((REAL)sum / floored);
    *used = to_fixed((REAL)weight / floored);
  }
}

// The tapered cutoff's weight, (1 - d^2 / r^2)^2: 1 at d = 0, and it and its slope reach 0 at r,
// so pairs enter and leave the sum smoothly (a hard cutoff makes the cost a staircase).
inline REAL taper_weight(const REAL d2, const REAL inv_r2) {
  const REAL u = 1 - d2 * inv_r2;
  return u * u;
}

// exp(-d^T (A + B) d / (2 s2)) in peak units: the Gaussian of points' metrics A and B
// (KernelParams::metric: n n^T + w I held as n_x, n_y, n_z, w).
inline REAL metric_gaussian(REAL dx, REAL dy, REAL dz, __global const REAL* A,
                            __global const REAL* B, REAL s2) {
  const REAL across_a = A[0] * dx + A[1] * dy + A[2] * dz;
  const REAL across_b = B[0] * dx + B[1] * dy + B[2] * dz;
  const REAL quad =
      across_a * across_a + across_b * across_b + (A[3] + B[3]) * (dx * dx + dy * dy + dz * dz);
  return exp_nonpositive(quad * (-0.25 / s2));
}

// Pair (i, j) of a list (points p and covariances cov, or with `metric` metrics, as 3 and 6 per
// point): whether it counts (within r, scans min_gap apart), and then its exact weighted
// Gaussian *g and weight *w.
inline int listed_pair(__global const REAL* p, __global const REAL* cov, __global const uint* scan,
                       const uint i, const uint j, const REAL r2, const REAL s2, const uint min_gap,
                       const int taper, const int metric, ulong* g, ulong* w) {
  const REAL dx = p[3 * i] - p[3 * j];
  const REAL dy = p[3 * i + 1] - p[3 * j + 1];
  const REAL dz = p[3 * i + 2] - p[3 * j + 2];
  const REAL d2 = dx * dx + dy * dy + dz * dz;
  if (!(d2 <= r2 && scan_gap(scan[i], scan[j]) >= min_gap)) return 0;
  const REAL weight = taper ? taper_weight(d2, 1 / r2) : 1;
  *g = to_fixed(weight * (metric ? metric_gaussian(dx, dy, dz, cov + 6 * i, cov + 6 * j, s2)
                                 : gaussian(dx, dy, dz, cov + 6 * i, cov + 6 * j, s2)));
  *w = to_fixed(weight);
  return 1;
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void pair_sum(
    __global const REAL* p, __global const REAL* cov, __global const uint* scan,
    __global const uint* first, __global const uint* second, const uint n_pairs, const REAL r2,
    const REAL s2, const uint min_gap, const int taper, const int metric,
    __global ulong* partial_fixed, __global uint* partial_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint base = get_group_id(0) * (WG * ITEMS) + get_local_id(0);
  ulong sum = 0, weight = 0;
  uint count = 0;
  for (uint k = 0; k < ITEMS; ++k) {
    const uint n = base + k * WG;
    if (n < n_pairs) {
      ulong g, w;
      if (listed_pair(p, cov, scan, first[n], second[n], r2, s2, min_gap, taper, metric, &g, &w)) {
        sum += g;
        weight += w;
        ++count;
      }
    }
  }
  reduce_group(halves, counts, sum, weight, count, 0, partial_fixed, partial_counts);
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void self_sum(
    __global const REAL* cov, const uint n_points, const REAL s2, __global ulong* partial_fixed,
    __global uint* partial_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint base = get_group_id(0) * (WG * ITEMS) + get_local_id(0);
  ulong sum = 0;
  uint count = 0;
  for (uint k = 0; k < ITEMS; ++k) {
    const uint i = base + k * WG;
    if (i < n_points) {
      sum += to_fixed(gaussian(0, 0, 0, cov + 6 * i, cov + 6 * i, s2));
      ++count;
    }
  }
  reduce_group(halves, counts, sum, 0, count, 0, partial_fixed, partial_counts);
}

#ifdef cl_khr_int64_base_atomics
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
// The per-point mean's first pass fills, per point i, point_sums[2i] with the exact sum of its
// weighted Gaussians, point_sums[2i + 1] with that of their weights (the taper's; without it the
// number of partners, in units of one), and point_counts[i] with the pairs counted from i as their
// first end, so that the counts add up to the pairs. Integer atomics, whose order cannot change
// an exact sum; the host zeroes all three first and bounds the partners of any point below
// 2^24, so that no sum overflows.
// Over a pair list: each counted pair adds its terms to both ends.
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void pair_point_sums(
    __global const REAL* p, __global const REAL* cov, __global const uint* scan,
    __global const uint* first, __global const uint* second, const uint n_pairs, const REAL r2,
    const REAL s2, const uint min_gap, const int taper, const int metric,
    __global ulong* point_sums, __global uint* point_counts) {
  const uint base = get_group_id(0) * (WG * ITEMS) + get_local_id(0);
  for (uint k = 0; k < ITEMS; ++k) {
    const uint n = base + k * WG;
    if (n < n_pairs) {
      const uint i = first[n], j = second[n];
      ulong g, fw;
      if (listed_pair(p, cov, scan, i, j, r2, s2, min_gap, taper, metric, &g, &fw)) {
        const ulong w = taper ? fw : 1;
        atom_add(&point_sums[2 * i], g);
        atom_add(&point_sums[2 * i + 1], w);
        atom_add(&point_sums[2 * j], g);
        atom_add(&point_sums[2 * j + 1], w);
        atomic_inc(&point_counts[i]);
      }
    }
  }
}
#endif

// Second pass: the points' means, the number of points with a partner and the pairs, reduced.
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void point_means(
    __global const ulong* point_sums, __global const uint* point_counts, const uint n_points,
    const int taper, const REAL partner_floor, __global ulong* partial_fixed,
    __global uint* partial_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint i = get_global_id(0);
  ulong mean = 0, used = 0;
  uint count = 0;
  if (i < n_points) {
    count = point_counts[i];
    const ulong weight = point_sums[2 * i + 1];
    point_mean(point_sums[2 * i], taper ? weight : weight << FIX_BITS, partner_floor * FIX_ONE,
               &mean, &used);
  }
  reduce_group(halves, counts, mean, used, count, 0, partial_fixed, partial_counts);
}
