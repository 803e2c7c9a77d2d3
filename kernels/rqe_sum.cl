// Gaussian pair sum of the Renyi quadratic entropy.
// The host prepends: REAL (double), REALV and VW (its vector type and width), WG (work-group
// size), ITEMS (pairs per work-item).
// Points: p (3 per point), cov (upper triangle xx xy xz yy yz zz per point), scan (index of the
// point's scan). Pairs whose scans are fewer than min_gap apart are skipped.
// Each work-group writes one partial sum and count; the host adds them in order, so the result is
// the same bits on every run and for any number of threads.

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

// N(d; S) for S = (xx xy xz; xy yy yz; xz yz zz), with the inverse from the adjugate. One body
// for the scalar type and the vector type of the grid kernels (REALV, VW lanes).
#define DEFINE_GAUSSIAN_OF_S(NAME, T, EXP)                                                \
  inline T NAME(T dx, T dy, T dz, T xx, T xy, T xz, T yy, T yz, T zz) {                   \
    const T c_xx = yy * zz - yz * yz, c_xy = xz * yz - xy * zz, c_xz = xy * yz - xz * yy; \
    const T c_yy = xx * zz - xz * xz, c_yz = xy * xz - xx * yz, c_zz = xx * yy - xy * xy; \
    const T det = xx * c_xx + xy * c_xy + xz * c_xz;                                      \
    const T quad = dx * (c_xx * dx + c_xy * dy + c_xz * dz) +                             \
                   dy * (c_xy * dx + c_yy * dy + c_yz * dz) +                             \
                   dz * (c_xz * dx + c_yz * dy + c_zz * dz);                              \
    return EXP(-0.5 * quad / det) / sqrt(TWO_PI_CUBED * det);                             \
  }
DEFINE_GAUSSIAN_OF_S(gaussian_of_s, REAL, exp_nonpositive)
DEFINE_GAUSSIAN_OF_S(gaussian_of_s_v, REALV, exp_nonpositive_v)

// N(d; S), S = A + B + s2 I (A, B: upper triangles xx xy xz yy yz zz).
inline REAL gaussian(REAL dx, REAL dy, REAL dz, __global const REAL* A, __global const REAL* B,
                     REAL s2) {
  return gaussian_of_s(dx, dy, dz, A[0] + B[0] + s2, A[1] + B[1], A[2] + B[2], A[3] + B[3] + s2,
                       A[4] + B[4], A[5] + B[5] + s2);
}

inline uint scan_gap(const uint a, const uint b) { return a > b ? a - b : b - a; }

// Fixed-shape tree reduction in local memory of a (sum, weight, count) triple: deterministic for
// a given WG. Group g writes element g of each output.
inline void reduce_group(__local REAL* sums, __local REAL* weights, __local uint* counts, REAL sum,
                         REAL weight, uint count, __global REAL* partial_sums,
                         __global REAL* partial_weights, __global uint* partial_counts) {
  const uint lid = get_local_id(0);
  sums[lid] = sum;
  weights[lid] = weight;
  counts[lid] = count;
  barrier(CLK_LOCAL_MEM_FENCE);
  for (uint stride = WG / 2; stride > 0; stride >>= 1) {
    if (lid < stride) {
      sums[lid] += sums[lid + stride];
      weights[lid] += weights[lid + stride];
      counts[lid] += counts[lid + stride];
    }
    barrier(CLK_LOCAL_MEM_FENCE);
  }
  if (lid == 0) {
    const uint g = get_group_id(0);
    partial_sums[g] = sums[0];
    partial_weights[g] = weights[0];
    partial_counts[g] = counts[0];
  }
}

// The tapered cutoff's weight, (1 - d^2 / r^2)^2: 1 at d = 0, and it and its slope reach 0 at r,
// so pairs enter and leave the sum smoothly (a hard cutoff makes the cost a staircase).
inline REAL taper_weight(const REAL d2, const REAL inv_r2) {
  const REAL u = 1 - d2 * inv_r2;
  return u * u;
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void pair_sum(
    __global const REAL* p, __global const REAL* cov, __global const uint* scan,
    __global const uint* first, __global const uint* second, const uint n_pairs, const REAL r2,
    const REAL s2, const uint min_gap, const int taper, __global REAL* partial_sums,
    __global REAL* partial_weights, __global uint* partial_counts) {
  __local REAL sums[WG], weights[WG];
  __local uint counts[WG];
  const uint base = get_group_id(0) * (WG * ITEMS) + get_local_id(0);
  const REAL inv_r2 = 1 / r2;
  REAL sum = 0, weight = 0;
  uint count = 0;
  for (uint k = 0; k < ITEMS; ++k) {
    const uint n = base + k * WG;
    if (n < n_pairs) {
      const uint i = first[n], j = second[n];
      const REAL dx = p[3 * i] - p[3 * j];
      const REAL dy = p[3 * i + 1] - p[3 * j + 1];
      const REAL dz = p[3 * i + 2] - p[3 * j + 2];
      const REAL d2 = dx * dx + dy * dy + dz * dz;
      if (d2 <= r2 && scan_gap(scan[i], scan[j]) >= min_gap) {
        const REAL w = taper ? taper_weight(d2, inv_r2) : 1;
        sum += w * gaussian(dx, dy, dz, cov + 6 * i, cov + 6 * j, s2);
        weight += w;
        ++count;
      }
    }
  }
  reduce_group(sums, weights, counts, sum, weight, count, partial_sums, partial_weights,
               partial_counts);
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void self_sum(
    __global const REAL* cov, const uint n_points, const REAL s2, __global REAL* partial_sums,
    __global REAL* partial_weights, __global uint* partial_counts) {
  __local REAL sums[WG], weights[WG];
  __local uint counts[WG];
  const uint base = get_group_id(0) * (WG * ITEMS) + get_local_id(0);
  REAL sum = 0;
  uint count = 0;
  for (uint k = 0; k < ITEMS; ++k) {
    const uint i = base + k * WG;
    if (i < n_points) {
      sum += gaussian(0, 0, 0, cov + 6 * i, cov + 6 * i, s2);
      ++count;
    }
  }
  reduce_group(sums, weights, counts, sum, count, count, partial_sums, partial_weights,
               partial_counts);
}
