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

// Points drawn over voxels lo .. lo + extent on each axis (both ends taken on x), with repeats,
// in shuffled order.
void check_extent(std::int64_t lo, std::int64_t extent, std::uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<std::int64_t> coordinate(lo, lo + extent);
  std::vector<Cell> distinct(300);
  for (Cell& c : distinct) c = {coordinate(rng), coordinate(rng), coordinate(rng)};
  distinct[1][0] = lo;
  distinct[2][0] = lo + extent;
  std::uniform_int_distribution<std::size_t> pick(0, distinct.size() - 1);
  std::vector<Cell> cells;
  std::vector<std::uint32_t> group;
  for (std::uint32_t k = 0; k < 5000; ++k) {
    cells.push_back(distinct[pick(rng)]);
    group.push_back(7 * k % 5003);  // points not in order
  }
  expect_sorted_as_brute_force(cells, group);
}

constexpr std::int64_t kPacks = std::int64_t{1} << 21;  // voxels an axis that pack

TEST(VoxelSort, PackedKeysSortAsTheVoxels) {
  check_extent(-3, 7, 1);
  check_extent(-kPacks / 2, kPacks - 1, 2);  // the widest extent that packs
}

TEST(VoxelSort, RankedKeysSortAsTheVoxelsBeyondWhatPacks) {
  check_extent(-kPacks / 2, kPacks, 3);  // one voxel more: ranked
  // Packed, z = 2^21 would spill into y and pass for (0, 1, 0).
  expect_sorted_as_brute_force({{0, 0, kPacks}, {0, 1, 0}, {0, 0, 0}}, {0, 1, 2});
  expect_sorted_as_brute_force({{0, kPacks, 0}, {1, 0, 0}, {0, 0, 0}}, {0, 1, 2});
  check_extent(-(std::int64_t{1} << 40), std::int64_t{1} << 41, 4);
  check_extent(-(std::int64_t{1} << 62), std::int64_t{1} << 62 | (std::int64_t{1} << 61), 5);
}

TEST(VoxelSort, EmptyAndSingle) {
  expect_sorted_as_brute_force({}, {});
  expect_sorted_as_brute_force({{-5, 3, 9}}, {42});
}

}  // namespace
}  // namespace rqecal
