// The refinement's voxel sort against std::sort of (voxel, point): the same order, and equal keys
// exactly for equal voxels, whether the voxels pack into 64 bits or are ranked.
#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "voxel_sort.hpp"

namespace rqecal {
namespace {

using Cell = std::array<std::int64_t, 3>;

void expect_sorted_as_brute_force(const std::vector<Cell>& cells,
                                  const std::vector<std::uint32_t>& group) {
  std::vector<std::pair<Cell, std::uint32_t>> brute;
  for (std::size_t k = 0; k < cells.size(); ++k) brute.push_back({cells[k], group[k]});
  std::sort(brute.begin(), brute.end());
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed;
  sort_by_voxel(cells, group, &keyed);
  ASSERT_EQ(keyed.size(), brute.size());
  for (std::size_t n = 0; n < keyed.size(); ++n) {
    ASSERT_EQ(keyed[n].second, brute[n].second) << n;
    if (n > 0) {
      EXPECT_EQ(keyed[n].first == keyed[n - 1].first, brute[n].first == brute[n - 1].first) << n;
      EXPECT_LE(keyed[n - 1].first, keyed[n].first) << n;
    }
  }
}

// Points drawn over `span` voxels per axis from a negative corner, with repeats, in shuffled
// order.
void check_span(std::int64_t span, std::uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<std::int64_t> coordinate(-span / 2, span / 2 - 1);
  std::vector<Cell> distinct(300);
  for (Cell& c : distinct) c = {coordinate(rng), coordinate(rng), coordinate(rng)};
  distinct[1][0] = -span / 2;  // the span's ends
  distinct[2][0] = span / 2 - 1;
  std::uniform_int_distribution<std::size_t> pick(0, distinct.size() - 1);
  std::vector<Cell> cells;
  std::vector<std::uint32_t> group;
  for (std::uint32_t k = 0; k < 5000; ++k) {
    cells.push_back(distinct[pick(rng)]);
    group.push_back(7 * k % 5003);  // points not in order
  }
  expect_sorted_as_brute_force(cells, group);
}

TEST(VoxelSort, PackedKeysSortAsTheVoxels) {
  check_span(8, 1);
  check_span(std::int64_t{1} << 21, 2);  // the widest span that packs
}

TEST(VoxelSort, RankedKeysSortAsTheVoxelsBeyondWhatPacks) {
  check_span((std::int64_t{1} << 21) + 2, 3);
  check_span(std::int64_t{1} << 40, 4);
}

TEST(VoxelSort, EmptyAndSingle) {
  expect_sorted_as_brute_force({}, {});
  expect_sorted_as_brute_force({{-5, 3, 9}}, {42});
}

}  // namespace
}  // namespace rqecal
