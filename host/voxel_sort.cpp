#include "voxel_sort.hpp"

#include <algorithm>

namespace rqecal {

void sort_by_voxel(const std::vector<std::array<std::int64_t, 3>>& cells,
                   const std::vector<std::uint32_t>& group,
                   std::vector<std::pair<std::uint64_t, std::uint32_t>>* keyed) {
  constexpr int kBits = 21;
  std::array<std::int64_t, 3> lo = cells.empty() ? std::array<std::int64_t, 3>{} : cells[0];
  std::array<std::int64_t, 3> hi = lo;
  for (const std::array<std::int64_t, 3>& c : cells) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], c[a]);
      hi[a] = std::max(hi[a], c[a]);
    }
  }
  keyed->clear();
  // Differences in unsigned arithmetic: exact for any two int64s, where signed ones could
  // overflow.
  const auto above = [](std::int64_t c, std::int64_t low) {
    return static_cast<std::uint64_t>(c) - static_cast<std::uint64_t>(low);
  };
  bool packs = true;
  for (int a = 0; a < 3; ++a) packs = packs && above(hi[a], lo[a]) < (std::uint64_t{1} << kBits);
  if (packs) {
    for (std::size_t k = 0; k < cells.size(); ++k) {
      const auto at = [&](int a) { return above(cells[k][a], lo[a]); };
      keyed->push_back({at(0) << (2 * kBits) | at(1) << kBits | at(2), group[k]});
    }
    std::sort(keyed->begin(), keyed->end());
    return;
  }
  std::vector<std::uint32_t> by_voxel(cells.size());
  for (std::uint32_t k = 0; k < by_voxel.size(); ++k) by_voxel[k] = k;
  std::sort(by_voxel.begin(), by_voxel.end(), [&](std::uint32_t a, std::uint32_t b) {
    return cells[a] != cells[b] ? cells[a] < cells[b] : group[a] < group[b];
  });
  std::uint64_t rank = 0;
  for (std::size_t n = 0; n < by_voxel.size(); ++n) {
    if (n > 0 && cells[by_voxel[n]] != cells[by_voxel[n - 1]]) ++rank;
    keyed->push_back({rank, group[by_voxel[n]]});
  }
}

}  // namespace rqecal
