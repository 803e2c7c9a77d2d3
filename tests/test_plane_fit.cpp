// The refinement's patch trim against a wall of known geometry: another surface's returns beside
// it are left out, a pure wall keeps nearly all of its returns, and the plane is fitted again.
#include <gtest/gtest.h>

#include <random>

#include "plane_fit.hpp"

namespace rqecal {
namespace {

// A 1 m square of wall at x = 0 with 1 cm noise across it, then `floor` returns 6-15 cm in front
// of it along its lower edge (a corner's floor in the wall's voxel).
std::vector<Eigen::Vector3d> wall_with_floor(int wall, int floor) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0, 0.01);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> p;
  for (int k = 0; k < wall; ++k) p.emplace_back(noise(rng), u(rng), u(rng));
  for (int k = 0; k < floor; ++k) p.emplace_back(0.06 + 0.09 * u(rng), u(rng), 0.02 * u(rng));
  return p;
}

std::vector<std::uint32_t> all_of(std::size_t n) {
  std::vector<std::uint32_t> index(n);
  for (std::size_t k = 0; k < n; ++k) index[k] = static_cast<std::uint32_t>(k);
  return index;
}

double tilt_deg(const Plane& plane) {
  return std::acos(std::min(1.0, std::abs(plane.normal.x()))) * 180 / M_PI;
}

TEST(PlaneFit, FitsTheSmallestPrincipalAxis) {
  const std::vector<Eigen::Vector3d> p = wall_with_floor(4000, 0);
  Eigen::Vector3d stds;
  const Plane plane = fit_plane(p, all_of(p.size()), 0, p.size(), &stds);
  EXPECT_LT(tilt_deg(plane), 0.2);
  EXPECT_NEAR(stds[0], 0.01, 0.0005);
  EXPECT_NEAR(stds[1], 1 / std::sqrt(12.0), 0.01);  // uniform over 1 m
  EXPECT_NEAR(plane.centre.y(), 0.5, 0.02);
}

TEST(PlaneFit, TrimLeavesOutAnotherSurfacesReturns) {
  const int wall = 3000, floor = 90;  // 3 %: the voxel's stds still pass as flat (under 4 cm)
  const std::vector<Eigen::Vector3d> p = wall_with_floor(wall, floor);
  std::vector<std::uint32_t> members = all_of(p.size());
  Eigen::Vector3d stds;
  const Plane before = fit_plane(p, members, 0, members.size(), &stds);
  ASSERT_LT(stds[0], 0.04);
  trim_off_plane(p, 3, &members);
  std::size_t walls_kept = 0, floors_kept = 0;
  for (const std::uint32_t i : members) (i < wall ? walls_kept : floors_kept) += 1;
  EXPECT_EQ(floors_kept, 0u);
  EXPECT_GE(walls_kept, static_cast<std::size_t>(0.98 * wall));
  EXPECT_TRUE(std::is_sorted(members.begin(), members.end()));
  const Plane after = fit_plane(p, members, 0, members.size());
  EXPECT_GT(tilt_deg(before), 0.3);  // the floor tilts the untrimmed fit
  EXPECT_LT(tilt_deg(after), 0.2);
  EXPECT_LT(std::abs(after.centre.x()), 0.002);
}

TEST(PlaneFit, TrimKeepsAPureWallNearlyWhole) {
  const std::vector<Eigen::Vector3d> p = wall_with_floor(5000, 0);
  std::vector<std::uint32_t> members = all_of(p.size());
  trim_off_plane(p, 3, &members);
  // Two passes at 3 stds of a Gaussian leave out about 2 x 0.27 %.
  EXPECT_GE(members.size(), 4950u);
  EXPECT_LT(members.size(), 5000u);
}

}  // namespace
}  // namespace rqecal
