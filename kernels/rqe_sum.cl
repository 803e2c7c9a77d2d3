// Gaussian pair sum of the Renyi quadratic entropy.
// The host prepends: REAL (double), REALV and VW (its vector type and width), WG (work-group
// size), ITEMS (pairs per work-item).
// Points: p (3 per point), cov (upper triangle xx xy xz yy yz zz per point), scan (index of the
// point's scan). Pairs whose scans are fewer than min_gap apart are skipped.
// Each work-group writes one partial sum and count; the host adds them in order, so the result is
// the same bits on every run and for any number of threads.

#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define TWO_PI_CUBED 248.05021344239853

// N(d; S) for S = (xx xy xz; xy yy yz; xz yz zz), with the inverse from the adjugate. One body
// for the scalar type and the vector type of the grid kernels (REALV, VW lanes).
#define DEFINE_GAUSSIAN_OF_S(NAME, T)                                                     \
  inline T NAME(T dx, T dy, T dz, T xx, T xy, T xz, T yy, T yz, T zz) {                   \
    const T c_xx = yy * zz - yz * yz, c_xy = xz * yz - xy * zz, c_xz = xy * yz - xz * yy; \
    const T c_yy = xx * zz - xz * xz, c_yz = xy * xz - xx * yz, c_zz = xx * yy - xy * xy; \
    const T det = xx * c_xx + xy * c_xy + xz * c_xz;                                      \
    const T quad = dx * (c_xx * dx + c_xy * dy + c_xz * dz) +                             \
                   dy * (c_xy * dx + c_yy * dy + c_yz * dz) +                             \
                   dz * (c_xz * dx + c_yz * dy + c_zz * dz);                              \
    return exp(-0.5 * quad / det) / sqrt(TWO_PI_CUBED * det);                             \
  }
DEFINE_GAUSSIAN_OF_S(gaussian_of_s, REAL)
DEFINE_GAUSSIAN_OF_S(gaussian_of_s_v, REALV)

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
