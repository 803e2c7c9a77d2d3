// Surface normals over a uniform grid: each point's neighbours are met from its own cell's
// 27-cell block, their offsets' moments summed in candidate order, so no pair is stored. In
// crowded blocks every m-th candidate is enough.
#include "rqecal/planes.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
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

// Blocks with more candidates are sampled every m-th, m = candidates / this.
constexpr std::uint32_t kCandidatesPerNormal = 256;

}  // namespace

std::vector<Eigen::Vector3d> plane_normals(const std::vector<Eigen::Vector3d>& points,
                                           double radius, const PlaneOptions& options) {
  const std::size_t n = points.size();
  std::vector<Eigen::Vector3d> normals(n, Eigen::Vector3d::Zero());
  if (n == 0 || !(radius > 0)) return normals;
  Eigen::Vector3d lo = points.front();
  for (const Eigen::Vector3d& p : points) lo = lo.cwiseMin(p);
  const auto cell_of = [&](const Eigen::Vector3d& p) {
    const Eigen::Vector3d c = ((p - lo) / radius).array().floor();
    return std::array<std::int64_t, 3>{static_cast<std::int64_t>(c.z()),
                                       static_cast<std::int64_t>(c.y()),
                                       static_cast<std::int64_t>(c.x())};
  };
  // Points by (cell z, y, x, index): a total order, so the sums' order is fixed.
  std::vector<std::pair<std::array<std::int64_t, 3>, std::uint32_t>> keyed(n);
  for (std::size_t i = 0; i < n; ++i)
    keyed[i] = {cell_of(points[i]), static_cast<std::uint32_t>(i)};
  std::sort(keyed.begin(), keyed.end());
  std::vector<Eigen::Vector3d> sorted(n);
  for (std::size_t k = 0; k < n; ++k) sorted[k] = points[keyed[k].second];
  std::vector<Cell> cells;
  for (std::size_t k = 0; k < n; ++k) {
    const auto& key = keyed[k].first;
    if (cells.empty() || std::tie(cells.back().z, cells.back().y, cells.back().x) !=
                             std::tie(key[0], key[1], key[2])) {
      cells.push_back({key[0], key[1], key[2], static_cast<std::uint32_t>(k), 0});
    }
    cells.back().end = static_cast<std::uint32_t>(k + 1);
  }

  const double r2 = radius * radius, cos_tilt = std::cos(options.max_tilt);
  // Point k's normal from every m-th candidate of its cell's block (`ranges`, in order).
  const auto normal_of = [&](std::size_t k,
                             const std::vector<std::pair<std::uint32_t, std::uint32_t>>& ranges,
                             std::uint32_t m) -> Eigen::Vector3d {
    const Eigen::Vector3d& p = sorted[k];
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
    int count = 0;
    std::uint32_t next = 0, base = 0;  // positions in the block's candidates, one after another
    for (const auto& [b, e] : ranges) {
      for (; next < base + (e - b); next += m) {
        const std::uint32_t j = b + (next - base);
        if (j == k) continue;
        const Eigen::Vector3d d = sorted[j] - p;
        if (d.squaredNorm() > r2) continue;
        sum += d;
        outer += d * d.transpose();
        ++count;
      }
      base += e - b;
    }
    if (count < 5) return Eigen::Vector3d::Zero();  // too few neighbours for a plane
    const Eigen::Vector3d mean = sum / count;
    const Eigen::Matrix3d C = outer / count - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
    solver.computeDirect(C);
    const Eigen::Vector3d& l = solver.eigenvalues();
    // Neighbours along a line (one scan's) leave the normal undefined.
    if (l(1) < 0.01 * l(2) || l(0) > options.flatness * l(1)) return Eigen::Vector3d::Zero();
    const Eigen::Vector3d normal = solver.eigenvectors().col(0);
    if (std::abs(normal.z()) < cos_tilt) return Eigen::Vector3d::Zero();
    return normal;
  };
  in_two_halves(cells.size(), n >= kParallelPoints, [&](std::size_t begin, std::size_t end) {
    std::vector<std::pair<std::uint32_t, std::uint32_t>> ranges;
    for (std::size_t ci = begin; ci < end; ++ci) {
      const Cell& c = cells[ci];
      ranges.clear();
      std::uint32_t candidates = 0;
      for (std::int64_t dz = -1; dz <= 1; ++dz) {
        for (std::int64_t dy = -1; dy <= 1; ++dy) {
          // Cells x - 1 .. x + 1 of one (z, y) line are contiguous in the sorted cells.
          auto it = std::lower_bound(cells.begin(), cells.end(), 0, [&](const Cell& a, int) {
            return cell_before(a, c.z + dz, c.y + dy, c.x - 1);
          });
          for (; it != cells.end() && it->z == c.z + dz && it->y == c.y + dy && it->x <= c.x + 1;
               ++it) {
            ranges.emplace_back(it->begin, it->end);
            candidates += it->end - it->begin;
          }
        }
      }
      // A plane's normal needs a few hundred offsets, not the thousands of a crowded block.
      const std::uint32_t m = std::max<std::uint32_t>(1, candidates / kCandidatesPerNormal);
      for (std::uint32_t k = c.begin; k < c.end; ++k) {
        normals[keyed[k].second] = normal_of(k, ranges, m);
      }
    }
  });
  return normals;
}

}  // namespace rqecal
