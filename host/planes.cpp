// Surface normals over a uniform grid: each point's neighbours are met from its own cell's
// 27-cell block, their offsets' moments summed in candidate order, so no pair is stored. On
// crowded clouds every m-th point is enough as a neighbour.
#include "rqecal/planes.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <tuple>

#include "parallel.hpp"

namespace rqecal {
namespace {

struct Cell {
  std::int64_t z, y, x;
  std::uint32_t begin, end;  // its points in the sorted order
};

bool cell_before(const Cell& c, std::int64_t z, std::int64_t y, std::int64_t x) {
  return std::tie(c.z, c.y, c.x) < std::tie(z, y, x);
}

// Clouds whose blocks hold more points than this on average are sampled (below).
constexpr double kCandidatesPerNormal = 256;

// Points sorted by (cell z, y, x, index), a total order, and their occupied cells.
struct SortedGrid {
  std::vector<std::uint32_t> index;  // the points' indices in that order
  std::vector<Eigen::Vector3d> p;    // and their coordinates
  std::vector<Cell> cells;

  SortedGrid(const std::vector<Eigen::Vector3d>& points, const std::vector<std::uint32_t>& which,
             const Eigen::Vector3d& lo, double h) {
    std::vector<std::pair<std::array<std::int64_t, 3>, std::uint32_t>> keyed;
    keyed.reserve(which.size());
    for (const std::uint32_t i : which) {
      const Eigen::Vector3d c = ((points[i] - lo) / h).array().floor();
      keyed.push_back({{static_cast<std::int64_t>(c.z()), static_cast<std::int64_t>(c.y()),
                        static_cast<std::int64_t>(c.x())},
                       i});
    }
    std::sort(keyed.begin(), keyed.end());
    for (std::size_t k = 0; k < keyed.size(); ++k) {
      const auto& key = keyed[k].first;
      index.push_back(keyed[k].second);
      p.push_back(points[keyed[k].second]);
      if (cells.empty() || std::tie(cells.back().z, cells.back().y, cells.back().x) !=
                               std::tie(key[0], key[1], key[2])) {
        cells.push_back({key[0], key[1], key[2], static_cast<std::uint32_t>(k), 0});
      }
      cells.back().end = static_cast<std::uint32_t>(k + 1);
    }
  }

  // The point ranges of the 27 cells around cell c (of any grid with the same lo and h).
  void block(const Cell& c, std::vector<std::pair<std::uint32_t, std::uint32_t>>* ranges) const {
    ranges->clear();
    for (std::int64_t dz = -1; dz <= 1; ++dz) {
      for (std::int64_t dy = -1; dy <= 1; ++dy) {
        // Cells x - 1 .. x + 1 of one (z, y) line are contiguous in the sorted cells.
        auto it = std::lower_bound(cells.begin(), cells.end(), 0, [&](const Cell& a, int) {
          return cell_before(a, c.z + dz, c.y + dy, c.x - 1);
        });
        for (; it != cells.end() && it->z == c.z + dz && it->y == c.y + dy && it->x <= c.x + 1;
             ++it) {
          ranges->emplace_back(it->begin, it->end);
        }
      }
    }
  }
};

// plane_normals with one radius for the test and the direction (options.test_radius unused).
std::vector<SurfaceNormal> normals_within(const std::vector<Eigen::Vector3d>& points, double radius,
                                          const PlaneOptions& options) {
  const std::size_t n = points.size();
  std::vector<SurfaceNormal> normals(n);
  if (n == 0 || !(radius > 0)) return normals;
  Eigen::Vector3d lo = points.front();
  for (const Eigen::Vector3d& p : points) lo = lo.cwiseMin(p);
  std::vector<std::uint32_t> all(n);
  for (std::size_t i = 0; i < n; ++i) all[i] = static_cast<std::uint32_t>(i);
  const SortedGrid queries(points, all, lo, radius);
  const bool parallel = n >= kParallelPoints;

  // A plane's normal needs a few hundred neighbours, not the thousands of a crowded cloud: on
  // one, the neighbours come from every m-th point by index, m from the mean block's points
  // (so that which points are neighbours does not depend on where the cells fall).
  double candidates = 0;
  {
    std::vector<std::pair<std::uint32_t, std::uint32_t>> ranges;
    for (const Cell& c : queries.cells) {
      queries.block(c, &ranges);
      double in_block = 0;
      for (const auto& [b, e] : ranges) in_block += e - b;
      candidates += in_block * (c.end - c.begin);
    }
  }
  const auto m = static_cast<std::uint32_t>(
      std::max(1.0, std::floor(candidates / static_cast<double>(n) / kCandidatesPerNormal)));
  std::optional<SortedGrid> sampled_grid;  // m = 1: the neighbours are the queries' own grid
  if (m > 1) {
    std::vector<std::uint32_t> sampled;
    for (std::size_t i = 0; i < n; i += m) sampled.push_back(static_cast<std::uint32_t>(i));
    sampled_grid.emplace(points, sampled, lo, radius);
  }
  const SortedGrid& partners = sampled_grid ? *sampled_grid : queries;

  const double r2 = radius * radius, cos_tilt = std::cos(options.max_tilt);
  const double soft = std::max(1.0, options.softness);
  const double flat_lo = options.flatness / soft, flat_hi = options.flatness * soft;
  // Point i's surface from its partners in `ranges`.
  const auto normal_of =
      [&](std::uint32_t i,
          const std::vector<std::pair<std::uint32_t, std::uint32_t>>& ranges) -> SurfaceNormal {
    const Eigen::Vector3d& p = points[i];
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
    int count = 0;
    for (const auto& [b, e] : ranges) {
      for (std::uint32_t k = b; k < e; ++k) {
        if (partners.index[k] == i) continue;
        const Eigen::Vector3d d = partners.p[k] - p;
        if (d.squaredNorm() > r2) continue;
        sum += d;
        outer += d * d.transpose();
        ++count;
      }
    }
    if (count < 5) return {};  // too few neighbours for a plane
    const Eigen::Vector3d mean = sum / count;
    const Eigen::Matrix3d C = outer / count - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
    solver.computeDirect(C);
    const Eigen::Vector3d& l = solver.eigenvalues();
    // Neighbours along a line (one scan's) leave the normal undefined.
    if (l(1) < 0.01 * l(2) || l(0) > flat_hi * l(1)) return {};
    const Eigen::Vector3d normal = solver.eigenvectors().col(0);
    if (std::abs(normal.z()) < cos_tilt) return {};
    const double weight =
        l(0) <= flat_lo * l(1) ? 1 : std::log(flat_hi * l(1) / l(0)) / std::log(flat_hi / flat_lo);
    return {normal, weight};
  };
  in_two_halves(queries.cells.size(), parallel, [&](std::size_t begin, std::size_t end) {
    std::vector<std::pair<std::uint32_t, std::uint32_t>> ranges;
    for (std::size_t c = begin; c < end; ++c) {
      const Cell& cell = queries.cells[c];
      partners.block(cell, &ranges);
      for (std::uint32_t k = cell.begin; k < cell.end; ++k) {
        normals[queries.index[k]] = normal_of(queries.index[k], ranges);
      }
    }
  });
  return normals;
}

}  // namespace

std::vector<SurfaceNormal> plane_normals(const std::vector<Eigen::Vector3d>& points, double radius,
                                         const PlaneOptions& options) {
  if (!(options.test_radius > 0) || options.test_radius == radius) {
    return normals_within(points, radius, options);
  }
  std::vector<SurfaceNormal> surfaces = normals_within(points, options.test_radius, options);
  PlaneOptions any = options;
  any.flatness = 1;
  const std::vector<SurfaceNormal> directions = normals_within(points, radius, any);
  for (std::size_t i = 0; i < surfaces.size(); ++i) {
    if (surfaces[i].weight == 0) continue;
    if (directions[i].weight > 0) {
      surfaces[i].normal = directions[i].normal;
    } else {
      surfaces[i] = {};
    }
  }
  return surfaces;
}

}  // namespace rqecal
