// Gaussian pair sum with the neighbour search on the device. Points are sorted by the cell of a
// uniform grid of edge r / reach (reach 1 or 2), cells by key (z, y, x) and points by x within a
// cell, so the 2 reach + 1 cells of a row (fixed y and z) around a cell hold one run of points in
// ascending x. The host tabulates each cell's (2 reach + 1)^2 rows as point ranges, and groups of
// up to VW consecutive points of one line of cells. One work-item per group holds its points in
// the vector lanes, skips rows farther than r in y and z and reads, in each other row, the x
// window that can hold partners (binary-searched in long rows), each partner broadcast to the
// lanes. On the simulated room this tests 2.3 candidates per counted pair at reach 1, where the
// 27 whole cells test 4 (bench/RESULTS.md); reach 2 tests fewer on crowded clouds. Every pair is
// met once, from its first point in cell order.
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

// The pair maths' type: double, or with GRID_FLOAT float (positions relative to the grid's corner,
// so a float's 24 bits span the cloud's extent: 1 um at 16 m; the host refuses clouds over 1 km;
// the sums stay exact integers either way).
#if GRID_FLOAT
#define GREAL float
#define GREALV XCAT(float, VW)
#define MASK int
#define MASKV XCAT(int, VW)
#define TO_MASKV XCAT(convert_int, VW)
#define exp_grid_v exp_nonpositive_fv
#define gaussian_grid_v gaussian_of_s_fv
#else
#define GREAL REAL
#define GREALV REALV
#define MASK long
#define MASKV XCAT(long, VW)
#define TO_MASKV XCAT(convert_long, VW)
#define exp_grid_v exp_nonpositive_v
#define gaussian_grid_v gaussian_of_s_v
#endif

#if GRID_FLOAT
// exp(x) for x <= 0 in float, as exp_nonpositive: arguments clamped at -87, the rounding by
// 1.5 * 2^23, and the degree-7 Taylor polynomial (its error, 5e-9 relative, is below a float's
// rounding).
inline GREALV exp_nonpositive_fv(GREALV x) {
  x = max(x, (GREALV)-87.0f);
  const GREALV shifter = 12582912.0f;
  const GREALV t = x * 1.44269504f + shifter;
  const GREALV n = t - shifter;
  const GREALV f = (x - n * 0.693145751953125f) - n * 1.428606765330187e-06f;
  const GREALV f2 = f * f, f4 = f2 * f2;
  const GREALV q =
      ((1.0f + f) + f2 * (0.5f + f * (1.0f / 6.0f))) +
      f4 * (((1.0f / 24.0f) + f * (1.0f / 120.0f)) + f2 * ((1.0f / 720.0f) + f * (1.0f / 5040.0f)));
  return q * XCAT(as_float, VW)((XCAT(as_int, VW)(t) - XCAT(as_int, VW)(shifter) + 127) << 23);
}
DEFINE_GAUSSIAN_OF_S(gaussian_of_s_fv, GREALV, GREAL, exp_nonpositive_fv)
#endif

#define VLOAD XCAT(vload, VW)
#define VSTORE XCAT(vstore, VW)
#define LONGV XCAT(long, VW)
#define INTV XCAT(int, VW)
#define UINTV XCAT(uint, VW)
#define TO_LONGV XCAT(convert_long, VW)
#define TO_REALV XCAT(convert_double, VW)

__constant int kLanes[16] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};

// The grid's point data, structure of arrays so that a group's VW points load as vectors: p holds
// x, y, z blocks and cov the six covariance blocks (xx xy xz yy yz zz), each `stride` long; the
// host pads every block by VW entries so that a vector load past the last point stays inside the
// buffer (those lanes are masked).
// The pair kernel's form (Points.form): from the points' covariances; isotropic (no cov buffer
// read); or from their metrics (KernelParams::metric: M = n n^T + w I held as (n, w), the term
// exp(-d^T (M_i + M_j) d / (2 s2))).
#define FORM_COVARIANCE 0
#define FORM_ISOTROPIC 1
#define FORM_METRIC 2

typedef struct {
  __global const GREAL* p;
  __global const GREAL* cov;
  __global const uint* scan;
  uint stride;
  GREAL r2, s2;
  uint min_gap;
  int form, taper;
} Points;

// Per work-item accumulators, one lane per vector lane: exact sums of biased terms
// (to_fixed_biased_v), the vector steps that added them, and the count.
typedef struct {
  ULONGV sum, weight;
  MASKV count;
  ulong steps;
} Lanes;

// Adds VW pairs' terms to the lanes: squared distances d2, Gaussians g (peak units), mask ok.
// *g_fixed and *w_fixed get the lanes' biased terms (masked lanes: the bias alone).
inline void add_terms(const Points* pts, Lanes* acc, const GREALV d2, const MASKV ok, GREALV g,
                      ULONGV* g_fixed, ULONGV* w_fixed) {
  const GREALV zero = 0;
  g = select(zero, g, ok);
  if (pts->taper) {
    const GREAL inv_r2 = 1 / pts->r2;
    const GREALV u = 1 - d2 * inv_r2, w = select(zero, u * u, ok);
    *g_fixed = to_fixed_biased_v(TO_REALV(w * g));
    *w_fixed = to_fixed_biased_v(TO_REALV(w));
    acc->weight += *w_fixed;
  } else {
    *g_fixed = to_fixed_biased_v(TO_REALV(g));
  }
  acc->sum += *g_fixed;
  ++acc->steps;
  acc->count -= ok;  // true lanes are -1
}

// The sum of a vector's lanes (by halving at the host's width, 16).
inline ulong lane_sum(const ULONGV v) {
#if VW == 16
  const ulong8 v8 = v.lo + v.hi;
  const ulong4 a = v8.lo + v8.hi;
  const ulong2 b = a.lo + a.hi;
  return b.x + b.y;
#else
  ulong lanes[VW];
  VSTORE(v, 0, lanes);
  ulong s = 0;
  for (int l = 0; l < VW; ++l) s += lanes[l];
  return s;
#endif
}

// The grid's geometry: cell (cx, cy, cz) spans [lo + (c - reach) h, lo + (c - reach + 1) h) on
// each axis (h = r / reach without a skin), with the sorted cell keys and each cell's
// (2 reach + 1)^2 rows (dz, dy in -reach..reach, dz major) as point ranges [begin, end), each row
// the cells cx - reach .. cx + reach. With a skin, the grid is kept while no point has moved
// more than `move` (half the skin) since it was built: cells, rows and the x order are those of
// the build positions (x0, ascending in each row), h = (r + skin) / reach, and every bound
// widens by `move`.
typedef struct {
  GREAL lo_y, lo_z, h, move;
  int reach;
  __global const ulong* keys;
  __global const uint2* rows;
  __global const GREAL* x0;
} Grid;

// First index in [begin, end) whose x0 is >= x, or end.
inline uint first_x_at_least(__global const GREAL* x0, uint begin, uint end, const GREAL x) {
  while (begin < end) {
    const uint mid = begin + (end - begin) / 2;
    if (x0[mid] < x)
      begin = mid + 1;
    else
      end = mid;
  }
  return begin;
}

// Distance from v to the cell interval of index c along one axis, per lane (0 inside).
inline GREALV gap_to_cell_v(const GREALV v, const long c, const GREAL lo, const GREAL h,
                            const int reach) {
  const GREAL a = lo + (c - reach) * h, b = a + h;
  return max(max((GREALV)a - v, v - (GREALV)b), (GREALV)0);
}

// The partners within r of up to VW consecutive points of one line of cells (fixed y, z; cells at
// most one apart in x), one point per lane: they share their rows, so each row is set up and read
// once for all of them (on sparse logs, with rows of a few points, the set-up was most of the
// work of one work-item per point). Only partners after each point in cell order, so each pair
// is met once over all points; with `partner_sums` (two per point, as pair_point_sums), each
// partner's end of its pairs is added to it there. Without point covariances (isotropic) every
// pair has S = s2 I, so its term is exp(-d^2 / (2 s2)).
inline void visit_group(const Points* pts, const Grid* g, const uint first, const uint count,
                        __global const uint* point_cell, __global ulong* partner_sums,
                        Lanes* acc) {
  const uint n = pts->stride;
  __global const GREAL* p = pts->p;
  const UINTV lane = XCAT(convert_uint, VW)(VLOAD(0, kLanes));
  const UINTV self = (UINTV)first + lane;
  const MASKV valid = TO_MASKV(lane < (UINTV)count);
  const GREALV px = VLOAD(0, p + first), py = VLOAD(0, p + n + first),
               pz = VLOAD(0, p + 2 * n + first);
  const UINTV scan_i = VLOAD(0, pts->scan + first);
  const uint c_first = point_cell[first], c_last = point_cell[first + count - 1];
  const ulong key = g->keys[c_first];
  const long cy = key_y(key), cz = key_z(key);
  const GREAL r2 = pts->r2, h = g->h, minus_half_inv_s2 = -0.5 / pts->s2;
  const GREAL slack = 1e-7 * h;
  const GREALV zero = 0;
  __global const GREAL* c = pts->cov;
  GREALV ci[6];
  for (int a = 0; a < 6; ++a) {
    ci[a] = pts->form == FORM_ISOTROPIC ? zero : VLOAD(0, c + a * n + first);
  }
  const int side = 2 * g->reach + 1, n_rows = side * side;
  for (int k = 0; k < n_rows; ++k) {
    uint b = g->rows[n_rows * c_first + k].x, e = g->rows[n_rows * c_last + k].y;
    b = max(b, first + 1);
    if (b >= e) continue;
    const long dz = k / side - g->reach, dy = k % side - g->reach;
    const GREALV ez = max(gap_to_cell_v(pz, cz + dz, g->lo_z, h, g->reach) - slack - g->move, zero);
    const GREALV ey = max(gap_to_cell_v(py, cy + dy, g->lo_y, h, g->reach) - slack - g->move, zero);
    const GREALV e2 = ey * ey + ez * ez;
    const MASKV near = valid & (e2 <= r2);
    if (!any(near)) continue;
    if (e - b > SHORT_ROW) {  // the x window that holds every lane's partners
      const GREALV w = sqrt(max(r2 - e2, zero)) + slack + g->move;
      GREAL lo_lanes[VW], hi_lanes[VW];
      VSTORE(select((GREALV)INFINITY, px - w, near), 0, lo_lanes);
      VSTORE(select((GREALV)-INFINITY, px + w, near), 0, hi_lanes);
      GREAL lo = lo_lanes[0], hi = hi_lanes[0];
      for (int l = 1; l < VW; ++l) {
        lo = min(lo, lo_lanes[l]);
        hi = max(hi, hi_lanes[l]);
      }
      const uint row_end = e;
      b = first_x_at_least(g->x0, b, row_end, lo);
      e = first_x_at_least(g->x0, b, row_end, nextafter(hi, (GREAL)INFINITY));
    }
    for (uint j = b; j < e; ++j) {
      const GREALV dx = px - p[j], dy = py - p[n + j], dz = pz - p[2 * n + j];
      const GREALV d2 = dx * dx + dy * dy + dz * dz;
      MASKV ok = valid & (d2 <= r2) & TO_MASKV((UINTV)j > self);
      if (pts->min_gap > 0) {
        ok &= TO_MASKV(abs_diff(scan_i, (UINTV)pts->scan[j]) >= (UINTV)pts->min_gap);
      }
      // A candidate no lane counts is skipped, except for the isotropic sum without a scan gap:
      // there some lane nearly always counts, and the branch cost more than it saved; with a
      // gap, the near scans' candidates make it pay (1.1-1.2x, bench/RESULTS.md).
      if ((pts->form != FORM_ISOTROPIC || pts->min_gap > 0) && !any(ok)) continue;
      GREALV gv;
      if (pts->form == FORM_ISOTROPIC) {
        gv = exp_grid_v(d2 * minus_half_inv_s2);
      } else if (pts->form == FORM_METRIC) {  // M = n n^T + w I: (n_x, n_y, n_z, w)
        const GREALV across_i = ci[0] * dx + ci[1] * dy + ci[2] * dz;
        const GREALV across_j = c[j] * dx + c[n + j] * dy + c[2 * n + j] * dz;
        const GREALV quad = across_i * across_i + across_j * across_j + (ci[3] + c[3 * n + j]) * d2;
        gv = exp_grid_v(quad * (GREAL)(0.5 * minus_half_inv_s2));
      } else {
        const GREAL s2 = pts->s2;
        gv = gaussian_grid_v(dx, dy, dz, ci[0] + c[j] + s2, ci[1] + c[n + j], ci[2] + c[2 * n + j],
                             ci[3] + c[3 * n + j] + s2, ci[4] + c[4 * n + j],
                             ci[5] + c[5 * n + j] + s2, s2 * s2 * s2);
      }
      ULONGV g_fixed, w_fixed;
      add_terms(pts, acc, d2, ok, gv, &g_fixed, &w_fixed);
#ifdef cl_khr_int64_base_atomics
      if (partner_sums && any(ok)) {  // exact integers: the atomics' order cannot change a sum
        const ulong bias = FIX_BIAS * VW;
        atom_add(&partner_sums[2 * j], lane_sum(g_fixed) - bias);
        atom_add(&partner_sums[2 * j + 1], pts->taper
                                               ? lane_sum(w_fixed) - bias
                                               : -lane_sum(XCAT(as_ulong, VW)(TO_LONGV(ok))));
      }
#endif
    }
  }
}

inline Points make_points(__global const GREAL* p, __global const GREAL* cov,
                          __global const uint* scan, const uint stride, const GREAL r2,
                          const GREAL s2, const uint min_gap, const int form, const int taper) {
  Points pts = {p, cov, scan, stride, r2, s2, min_gap, form, taper};
  return pts;
}

inline Grid make_grid(const GREAL lo_y, const GREAL lo_z, const GREAL h, const GREAL move,
                      const int reach, __global const ulong* keys, __global const uint2* rows,
                      __global const GREAL* x0) {
  Grid g = {lo_y, lo_z, h, move, reach, keys, rows, x0};
  return g;
}

#define GRID_KERNEL_ARGS                                                                      \
  __global const GREAL *p, __global const GREAL *cov, __global const uint *scan,              \
      __global const ulong *cell_keys, __global const uint2 *rows,                            \
      __global const uint *point_cell, __global const GREAL *x0, const uint n_points,         \
      const uint stride, const GREAL lo_y, const GREAL lo_z, const GREAL h, const GREAL move, \
      const int reach, const GREAL r2, const GREAL s2, const uint min_gap, const int form,    \
      const int taper

// A group's points, one per lane: the exact sum of each point's terms, of their weights (the
// taper's, or without it one per partner) and its partner count.
typedef struct {
  ulong sum[VW], weight[VW];
  uint count[VW];
} PointSums;

inline void group_point_sums(const Grid* grid, const Points* pts, const uint2 group,
                             __global const uint* point_cell, __global ulong* partner_sums,
                             PointSums* out) {
  Lanes acc = {0, 0, 0, 0};
  visit_group(pts, grid, group.x, group.y, point_cell, partner_sums, &acc);
  MASK counts[VW];
  VSTORE(acc.sum, 0, out->sum);
  VSTORE(acc.weight, 0, out->weight);
  VSTORE(acc.count, 0, counts);
  for (int l = 0; l < VW; ++l) {  // take the biases off (to_fixed_biased_v)
    out->count[l] = (uint)counts[l];
    out->sum[l] -= acc.steps * FIX_BIAS;
    out->weight[l] = pts->taper ? out->weight[l] - acc.steps * FIX_BIAS
                                : (ulong)out->count[l] << FIX_BITS;
  }
}

// The paper's sum, each pair once, and the points' self terms; one group of points (groups[g]:
// first point, count) per work-item.
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_sum(
    GRID_KERNEL_ARGS, __global const uint2* groups, const uint n_groups,
    __global ulong* partial_fixed, __global uint* partial_counts, __global ulong* partial_self,
    __global uint* partial_self_counts) {
  __local ulong halves[4 * WG];
  __local uint counts[2 * WG];
  const uint gid = get_global_id(0);
  ulong sum = 0, weight = 0, self = 0;
  uint count = 0, flagged = 0;
  if (gid < n_groups) {
    const Points pts = make_points(p, cov, scan, stride, r2, s2, min_gap, form, taper);
    const Grid grid = make_grid(lo_y, lo_z, h, move, reach, cell_keys, rows, x0);
    const uint2 group = groups[gid];
    PointSums point;
    group_point_sums(&grid, &pts, group, point_cell, 0, &point);
    for (uint l = 0; l < group.y; ++l) {
      const uint i = group.x + l, n = stride;
      sum += point.sum[l];
      weight += point.weight[l];
      count += point.count[l];
      flagged += point.count[l] >= MAX_PARTNERS;
      if (min_gap == 0) {
        self += to_fixed(form != FORM_COVARIANCE
                             ? 1
                             : gaussian_of_s(0, 0, 0, 2 * cov[i] + s2, 2 * cov[n + i],
                                             2 * cov[2 * n + i], 2 * cov[3 * n + i] + s2,
                                             2 * cov[4 * n + i], 2 * cov[5 * n + i] + s2,
                                             s2 * s2 * s2));
      }
    }
  }
  reduce_group(halves, counts, sum, weight, count, flagged, partial_fixed, partial_counts);
  reduce_group(halves, counts, self, 0, 0, 0, partial_self, partial_self_counts);
}

#ifdef cl_khr_int64_base_atomics
// The per-point mean, first pass (the sums of pair_point_sums; point_means is the second pass):
// a group adds each pair, met once from its first end, to both ends' sums, its own points' from
// its lanes and the partner's by atomics. A pair's term is the same bits from either end, so
// this gives the bits of meeting each pair from both ends, at half the pair arithmetic and two
// atomics per partner and group (bench/RESULTS.md).
__kernel __attribute__((reqd_work_group_size(WG, 1, 1))) void grid_point_sums(
    GRID_KERNEL_ARGS, __global const uint2* groups, const uint n_groups,
    __global ulong* point_sums, __global uint* point_counts) {
  const uint gid = get_global_id(0);
  if (gid >= n_groups) return;
  const Points pts = make_points(p, cov, scan, stride, r2, s2, min_gap, form, taper);
  const Grid grid = make_grid(lo_y, lo_z, h, move, reach, cell_keys, rows, x0);
  const uint2 group = groups[gid];
  PointSums point;
  group_point_sums(&grid, &pts, group, point_cell, point_sums, &point);
  for (uint l = 0; l < group.y; ++l) {
    const uint i = group.x + l;
    point_counts[i] = point.count[l];  // its only writer
    if (point.count[l] == 0) continue;
    atom_add(&point_sums[2 * i], point.sum[l]);
    atom_add(&point_sums[2 * i + 1], taper ? point.weight[l] : point.count[l]);
  }
}
#endif
