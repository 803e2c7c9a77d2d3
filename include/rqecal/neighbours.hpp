#pragma once
// Radius neighbour pairs over a point cloud, from a FLANN kd-tree.
#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace rqecal {

// Pairs (first[n], second[n]) with first < second, sorted by (first, second).
struct PairList {
  std::vector<std::uint32_t> first;
  std::vector<std::uint32_t> second;
  std::uint64_t version = 0;  // bumped on every rebuild, so backends can keep a device copy

  std::size_t size() const { return first.size(); }
};

// All pairs i < j with |p_i - p_j| <= radius (inclusive). Deterministic: the result does not
// depend on the thread count. threads = 0 uses the hardware concurrency.
void radius_pairs(const std::vector<Eigen::Vector3d>& points, double radius, PairList* pairs,
                  int threads = 0);

}  // namespace rqecal
