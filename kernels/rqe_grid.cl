// Gaussian pair sum with the neighbour search on the device: points sorted by cell of a uniform
// grid (cell edge = radius), one work-item per point, visiting its own cell (partners after it)
// and the 13 cells of the half stencil, so that every pair within the radius is met once.
// The host prepends: REAL (double), WG (work-group size). Shares gaussian() and reduce_group()
// with rqe_sum.cl, which the host compiles in front of this file.

#define KEY_BITS 21
#define KEY_MASK ((1UL << KEY_BITS) - 1UL)

inline ulong cell_key(long cx, long cy, long cz) {
  return ((ulong)cz << (2 * KEY_BITS)) | ((ulong)cy << KEY_BITS) | (ulong)cx;
}

// Index of `key` among the sorted cell keys, or -1.
inline int find_cell(__global const ulong* keys, const int n_cells, const ulong key) {
  int lo = 0, hi = n_cells - 1;
  while (lo <= hi) {
    const int mid = (lo + hi) >> 1;
    const ulong k = keys[mid];
    if (k == key) return mid;
    if (k < key) lo = mid + 1;
    else hi = mid - 1;
  }
  return -1;
}

__constant int kStencil[13][3] = {{1, 0, 0},  {-1, 1, 0}, {0, 1, 0},  {1, 1, 0},  {-1, -1, 1},
                                  {0, -1, 1}, {1, -1, 1}, {-1, 0, 1}, {0, 0, 1},  {1, 0, 1},
                                  {-1, 1, 1}, {0, 1, 1},  {1, 1, 1}};

// Without point covariances (isotropic != 0) every pair has S = s2 I, so the sum is of
// exp(-d^2 / (2 s2)) alone and the caller applies the common normalisation once.
inline void accumulate(__global const REAL* p, __global const REAL* cov, __global const uint* scan,
                       const uint i, const uint begin, const uint end, const REAL r2,
                       const REAL s2, const uint min_gap, const int isotropic, const int taper,
                       REAL* sum, REAL* weight, uint* count) {
  const REAL px = p[3 * i], py = p[3 * i + 1], pz = p[3 * i + 2];
  const uint scan_i = scan[i];
  const REAL minus_half_inv_s2 = -0.5 / s2, inv_r2 = 1 / r2;
  for (uint j = begin; j < end; ++j) {
    const REAL dx = px - p[3 * j], dy = py - p[3 * j + 1], dz = pz - p[3 * j + 2];
    const REAL d2 = dx * dx + dy * dy + dz * dz;
    if (d2 <= r2 && scan_gap(scan_i, scan[j]) >= min_gap) {
      const REAL g = isotropic ? exp(d2 * minus_half_inv_s2)
                               : gaussian(dx, dy, dz, cov + 6 * i, cov + 6 * j, s2);
      if (taper) {
        const REAL w = taper_weight(d2, inv_r2);
        *sum += w * g;
        *weight += w;
      } else {
        *sum += g;
      }
      ++*count;
    }
  }
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_sum(
    __global const REAL* p, __global const REAL* cov, __global const uint* scan,
    __global const ulong* cell_keys, __global const uint* cell_start,
    __global const uint* point_cell, const uint n_points, const int n_cells, const REAL r2,
    const REAL s2, const uint min_gap, const int isotropic, const int taper,
    __global REAL* partial_sums, __global REAL* partial_weights, __global uint* partial_counts,
    __global REAL* partial_self) {
  __local REAL sums[WG], weights[WG];
  __local uint counts[WG];
  const uint i = get_global_id(0);
  REAL sum = 0, weight = 0, self = 0;
  uint count = 0;
  if (i < n_points) {
    const uint c = point_cell[i];
    accumulate(p, cov, scan, i, i + 1, cell_start[c + 1], r2, s2, min_gap, isotropic, taper, &sum,
               &weight, &count);
    const ulong key = cell_keys[c];
    const long cx = (long)(key & KEY_MASK), cy = (long)((key >> KEY_BITS) & KEY_MASK),
               cz = (long)(key >> (2 * KEY_BITS));
    for (int s = 0; s < 13; ++s) {
      const int n = find_cell(cell_keys, n_cells,
                              cell_key(cx + kStencil[s][0], cy + kStencil[s][1],
                                       cz + kStencil[s][2]));
      if (n >= 0) {
        accumulate(p, cov, scan, i, cell_start[n], cell_start[n + 1], r2, s2, min_gap, isotropic,
                   taper, &sum, &weight, &count);
      }
    }
    const REAL norm = 1.0 / sqrt(TWO_PI_CUBED * s2 * s2 * s2);  // N(0; s2 I)
    if (isotropic) sum *= norm;
    if (!taper) weight = count;
    if (min_gap == 0) self = isotropic ? norm : gaussian(0, 0, 0, cov + 6 * i, cov + 6 * i, s2);
  }
  const uint groups = get_num_groups(0);
  reduce_group(sums, weights, counts, sum, weight, count, partial_sums, partial_weights,
               partial_counts);
  // The self terms reuse the local buffers after the first reduction.
  reduce_group(sums, weights, counts, self, 0, 0, partial_self, partial_weights + groups,
               partial_counts + groups);
}

// The per-point mean: every point averages the (weighted) Gaussians over its own partners, over
// the full 27-cell stencil, so each pair is met twice, once from each end. Group sums: sum of the
// point means, number of points with a partner, partner count (twice the pairs).
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_point_mean(
    __global const REAL* p, __global const REAL* cov, __global const uint* scan,
    __global const ulong* cell_keys, __global const uint* cell_start,
    __global const uint* point_cell, const uint n_points, const int n_cells, const REAL r2,
    const REAL s2, const uint min_gap, const int isotropic, const int taper,
    __global REAL* partial_sums, __global REAL* partial_weights, __global uint* partial_counts) {
  __local REAL sums[WG], weights[WG];
  __local uint counts[WG];
  const uint i = get_global_id(0);
  REAL mean = 0, used = 0;
  uint count = 0;
  if (i < n_points) {
    const uint c = point_cell[i];
    REAL sum = 0, weight = 0;
    const ulong key = cell_keys[c];
    const long cx = (long)(key & KEY_MASK), cy = (long)((key >> KEY_BITS) & KEY_MASK),
               cz = (long)(key >> (2 * KEY_BITS));
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          const int n = (dx | dy | dz) == 0
                            ? (int)c
                            : find_cell(cell_keys, n_cells, cell_key(cx + dx, cy + dy, cz + dz));
          if (n < 0) continue;
          // Split the own cell around i so that i is not its own partner.
          const uint begin = cell_start[n], end = cell_start[n + 1];
          if (n == (int)c) {
            accumulate(p, cov, scan, i, begin, i, r2, s2, min_gap, isotropic, taper, &sum,
                       &weight, &count);
            accumulate(p, cov, scan, i, i + 1, end, r2, s2, min_gap, isotropic, taper, &sum,
                       &weight, &count);
          } else {
            accumulate(p, cov, scan, i, begin, end, r2, s2, min_gap, isotropic, taper, &sum,
                       &weight, &count);
          }
        }
      }
    }
    if (!taper) weight = count;
    if (count > 0 && weight > 0) {
      if (isotropic) sum *= 1.0 / sqrt(TWO_PI_CUBED * s2 * s2 * s2);
      mean = sum / weight;
      used = 1;
    }
  }
  reduce_group(sums, weights, counts, mean, used, count, partial_sums, partial_weights,
               partial_counts);
}
