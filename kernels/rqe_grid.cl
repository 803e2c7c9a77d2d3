// Gaussian pair sum with the neighbour search on the device. Points are sorted by the cell of a
// uniform grid of edge r, cells by key (z, y, x) and points by x within a cell, so the three
// cells of a row (fixed y and z) around a cell hold one run of points in ascending x. The host
// tabulates each cell's 3 x 3 rows as point ranges. One work-item per point skips rows farther
// than r in y and z and binary-searches, in each other row, the x window that can hold partners:
// one run of consecutive points, read VW at a time. On the simulated room this tests 2.3
// candidates per counted pair, where the 27 whole cells test 4 (bench/RESULTS.md).
// The host prepends: REAL (double), REALV and VW (vector type and width), WG (work-group size).
// Shares gaussian_of_s() and reduce_group() with rqe_sum.cl, compiled in front of this file.

#define KEY_BITS 21
#define KEY_MASK ((1UL << KEY_BITS) - 1UL)

inline long key_y(const ulong key) { return (long)((key >> KEY_BITS) & KEY_MASK); }
inline long key_z(const ulong key) { return (long)(key >> (2 * KEY_BITS)); }

// Rows of at most this many points are read whole: the two binary searches cost more than the
// candidates they save (sparse log 492-516 -> 369-397 ms; dense logs within noise; 32 was slower
// on the 2 s point-mean row, bench/RESULTS.md).
#define SHORT_ROW 64

#define VLOAD XCAT(vload, VW)
#define VSTORE XCAT(vstore, VW)
#define LONGV XCAT(long, VW)
#define INTV XCAT(int, VW)
#define UINTV XCAT(uint, VW)
#define TO_LONGV XCAT(convert_long, VW)

__constant int kLanes[16] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};

// The grid's point data, structure of arrays so that VW consecutive partners load as vectors:
// p holds x, y, z blocks and cov the six covariance blocks (xx xy xz yy yz zz), each `stride`
// long; the host pads every block by VW entries so that a vector load past a cell's end stays
// inside the buffer (those lanes are masked).
typedef struct {
  __global const REAL* p;
  __global const REAL* cov;
  __global const uint* scan;
  uint stride;
  REAL r2, s2;
  uint min_gap;
  int isotropic, taper;
} Points;

// Per work-item accumulators, one lane per vector lane: exact sums of biased terms
// (to_fixed_biased_v), the vector steps that added them, and the count.
typedef struct {
  ULONGV sum, weight;
  LONGV count;
  ulong steps;
} Lanes;

// The lanes' sum with the biases of `steps` terms per lane taken off.
inline ulong lane_sum(const ULONGV v, const ulong steps) {
  ulong lanes[VW];
  VSTORE(v, 0, lanes);
  ulong s = 0;
  for (int k = 0; k < VW; ++k) s += lanes[k];
  return s - (ulong)VW * steps * FIX_BIAS;
}

inline uint lane_count(const LONGV v) {
  long lanes[VW];
  VSTORE(v, 0, lanes);
  uint n = 0;
  for (int k = 0; k < VW; ++k) n += (uint)lanes[k];
  return n;
}

// Adds point i's pairs with partners [begin, end), VW partners at a time, in units of the peak
// N(0; s2 I). Without point covariances (isotropic) every pair has S = s2 I, so that is
// exp(-d^2 / (2 s2)) alone.
inline void accumulate(const Points* pts, const uint i, const uint begin, const uint end,
                       Lanes* acc) {
  const uint n = pts->stride;
  __global const REAL* p = pts->p;
  const REAL px = p[i], py = p[n + i], pz = p[2 * n + i];
  const uint scan_i = pts->scan[i];
  const REAL minus_half_inv_s2 = -0.5 / pts->s2, inv_r2 = 1 / pts->r2;
  const INTV lanes = VLOAD(0, kLanes);
  for (uint j = begin; j < end; j += VW) {
    const REALV dx = px - VLOAD(0, p + j), dy = py - VLOAD(0, p + n + j),
                dz = pz - VLOAD(0, p + 2 * n + j);
    const REALV d2 = dx * dx + dy * dy + dz * dz;
    LONGV ok = (d2 <= pts->r2) & TO_LONGV(lanes < (INTV)(int)(end - j));
    if (pts->min_gap > 0) {
      const UINTV gap = abs_diff(VLOAD(0, pts->scan + j), (UINTV)scan_i);
      ok &= TO_LONGV(gap >= (UINTV)pts->min_gap);
    }
    if (!pts->isotropic && !any(ok)) continue;  // skip the costly Gaussian; exp is cheap
    REALV g;
    if (pts->isotropic) {
      g = exp_nonpositive_v(d2 * minus_half_inv_s2);
    } else {
      __global const REAL* c = pts->cov;
      const REAL s2 = pts->s2;
      g = gaussian_of_s_v(
          dx, dy, dz, c[i] + VLOAD(0, c + j) + s2, c[n + i] + VLOAD(0, c + n + j),
          c[2 * n + i] + VLOAD(0, c + 2 * n + j), c[3 * n + i] + VLOAD(0, c + 3 * n + j) + s2,
          c[4 * n + i] + VLOAD(0, c + 4 * n + j), c[5 * n + i] + VLOAD(0, c + 5 * n + j) + s2,
          s2 * s2 * s2);
    }
    const REALV zero = 0;
    g = select(zero, g, ok);
    if (pts->taper) {
      const REALV u = 1 - d2 * inv_r2, w = select(zero, u * u, ok);
      acc->sum += to_fixed_biased_v(w * g);
      acc->weight += to_fixed_biased_v(w);
    } else {
      acc->sum += to_fixed_biased_v(g);
    }
    ++acc->steps;
    acc->count -= ok;  // true lanes are -1
  }
}
// The grid's geometry: cell (cx, cy, cz) spans [lo + (c - 1) h, lo + c h) on each axis (h = r
// without a skin), with the sorted cell keys and each cell's nine rows (dz, dy in -1..1, dz
// major) as point ranges [begin, end). With a skin, the grid is kept while no point has moved
// more than `move` (half the skin) since it was built: cells, rows and the x order are those of
// the build positions (x0, ascending in each row), h = r + skin, and every bound below widens
// by `move`.
typedef struct {
  REAL lo_y, lo_z, h, move;
  __global const ulong* keys;
  __global const uint2* rows;
  __global const REAL* x0;
} Grid;

// First index in [begin, end) whose x0 is >= x, or end.
inline uint first_x_at_least(__global const REAL* x0, uint begin, uint end, const REAL x) {
  while (begin < end) {
    const uint mid = begin + (end - begin) / 2;
    if (x0[mid] < x)
      begin = mid + 1;
    else
      end = mid;
  }
  return begin;
}

// Distance from v to the cell interval of index c along one axis (0 inside).
inline REAL gap_to_cell(const REAL v, const long c, const REAL lo, const REAL h) {
  const REAL a = lo + (c - 1) * h, b = a + h;
  return v < a ? a - v : (v > b ? v - b : 0);
}

// Point i's partners within r: with `only_after`, only partners after i in cell order, so each
// pair is met once over all points; otherwise all but i itself.
inline void visit_partners(const Points* pts, const Grid* g, const uint i, const uint c,
                           const int only_after, Lanes* acc) {
  const uint n = pts->stride;
  const REAL px = pts->p[i], py = pts->p[n + i], pz = pts->p[2 * n + i];
  const ulong key = g->keys[c];
  const long cy = key_y(key), cz = key_z(key);
  const REAL r2 = pts->r2, h = g->h;
  const REAL slack = 1e-7 * h;  // rounding at cell faces must never prune a partner within r
  for (int k = 0; k < 9; ++k) {
    const uint2 row = g->rows[9 * c + k];
    // Rows below i's (lower z, or same z and lower y) end before i.
    if (row.x == row.y || (only_after && row.y <= i + 1)) continue;
    const REAL ez = max(gap_to_cell(pz, cz + k / 3 - 1, g->lo_z, h) - slack - g->move, (REAL)0);
    const REAL ey = max(gap_to_cell(py, cy + k % 3 - 1, g->lo_y, h) - slack - g->move, (REAL)0);
    const REAL e2 = ey * ey + ez * ez;
    if (e2 > r2) continue;
    uint b = row.x, e = row.y;
    if (e - b > SHORT_ROW) {  // a short row is cheaper to read whole than to search
      const REAL w = sqrt(r2 - e2) + slack + g->move;
      b = first_x_at_least(g->x0, row.x, row.y, px - w);
      e = first_x_at_least(g->x0, b, row.y, nextafter(px + w, (REAL)INFINITY));
    }
    if (only_after) {
      accumulate(pts, i, max(b, i + 1), e, acc);
    } else {
      accumulate(pts, i, b, min(e, i), acc);
      accumulate(pts, i, max(b, i + 1), e, acc);
    }
  }
}

inline Points make_points(__global const REAL* p, __global const REAL* cov,
                          __global const uint* scan, const uint stride, const REAL r2,
                          const REAL s2, const uint min_gap, const int isotropic, const int taper) {
  Points pts = {p, cov, scan, stride, r2, s2, min_gap, isotropic, taper};
  return pts;
}

inline Grid make_grid(const REAL lo_y, const REAL lo_z, const REAL h, const REAL move,
                      __global const ulong* keys, __global const uint2* rows,
                      __global const REAL* x0) {
  Grid g = {lo_y, lo_z, h, move, keys, rows, x0};
  return g;
}

#define GRID_KERNEL_ARGS                                                                        \
  __global const REAL *p, __global const REAL *cov, __global const uint *scan,                  \
      __global const ulong *cell_keys, __global const uint2 *rows,                              \
      __global const uint *point_cell, __global const REAL *x0, const uint n_points,            \
      const uint stride, const REAL lo_y, const REAL lo_z, const REAL h, const REAL move,       \
      const REAL r2, const REAL s2, const uint min_gap, const int isotropic, const int taper

// A point's weight: the sum of its partners' taper weights, or without the taper their number.
inline ulong point_weight(const Lanes* acc, const uint count, const int taper) {
  return taper ? lane_sum(acc->weight, acc->steps) : (ulong)count << FIX_BITS;
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_sum(
    GRID_KERNEL_ARGS, __global ulong* partial_fixed, __global uint* partial_counts,
    __global ulong* partial_self, __global uint* partial_self_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint i = get_global_id(0);
  ulong sum = 0, weight = 0, self = 0;
  uint count = 0;
  if (i < n_points) {
    const Points pts = make_points(p, cov, scan, stride, r2, s2, min_gap, isotropic, taper);
    const Grid grid = make_grid(lo_y, lo_z, h, move, cell_keys, rows, x0);
    Lanes acc = {0, 0, 0, 0};
    visit_partners(&pts, &grid, i, point_cell[i], 1, &acc);
    sum = lane_sum(acc.sum, acc.steps);
    count = lane_count(acc.count);
    weight = point_weight(&acc, count, taper);
    if (min_gap == 0) {
      const uint n = stride;
      self = to_fixed(isotropic ? 1
                                : gaussian_of_s(0, 0, 0, 2 * cov[i] + s2, 2 * cov[n + i],
                                                2 * cov[2 * n + i], 2 * cov[3 * n + i] + s2,
                                                2 * cov[4 * n + i], 2 * cov[5 * n + i] + s2,
                                                s2 * s2 * s2));
    }
  }
  reduce_group(halves, counts, sum, weight, count, count >= MAX_PARTNERS, partial_fixed,
               partial_counts);
  // The self terms reuse the local buffers after the first reduction.
  reduce_group(halves, counts, self, 0, 0, 0, partial_self, partial_self_counts);
}

// The per-point mean: every point averages the (weighted) Gaussians over its own partners, so
// each pair is met twice, once from each end. Group sums: sum of the point means, number of
// points with a partner (both exact, in FIX_BITS units), partner count (twice the pairs).
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_point_mean(
    GRID_KERNEL_ARGS, __global ulong* partial_fixed, __global uint* partial_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint i = get_global_id(0);
  ulong mean = 0, used = 0;
  uint count = 0;
  if (i < n_points) {
    const Points pts = make_points(p, cov, scan, stride, r2, s2, min_gap, isotropic, taper);
    const Grid grid = make_grid(lo_y, lo_z, h, move, cell_keys, rows, x0);
    Lanes acc = {0, 0, 0, 0};
    visit_partners(&pts, &grid, i, point_cell[i], 0, &acc);
    count = lane_count(acc.count);
    point_mean(lane_sum(acc.sum, acc.steps), point_weight(&acc, count, taper), count, &mean,
               &used);
  }
  reduce_group(halves, counts, mean, used, count, count >= MAX_PARTNERS, partial_fixed,
               partial_counts);
}
