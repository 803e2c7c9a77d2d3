// The FLANN radius pair list against brute force.
#include <gtest/gtest.h>

#include <random>

#include "rqecal/neighbours.hpp"

using namespace rqecal;

namespace {

PairList brute_force(const std::vector<Eigen::Vector3d>& p, double r) {
  PairList out;
  for (std::uint32_t i = 0; i < p.size(); ++i) {
    for (std::uint32_t j = i + 1; j < p.size(); ++j) {
      if ((p[i] - p[j]).squaredNorm() <= r * r) {
        out.first.push_back(i);
        out.second.push_back(j);
      }
    }
  }
  return out;
}

std::vector<Eigen::Vector3d> random_cloud(std::size_t n, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 2);
  std::vector<Eigen::Vector3d> p;
  for (std::size_t i = 0; i < n; ++i) p.emplace_back(u(rng), u(rng), 0.1 * u(rng));
  // Duplicates and exact-radius neighbours are where off-by-one conventions show.
  p.push_back(p[0]);
  p.push_back(p[1] + Eigen::Vector3d(0.25, 0, 0));
  return p;
}

}  // namespace

TEST(Neighbours, MatchesBruteForce) {
  for (const double r : {0.05, 0.25, 0.6}) {
    const auto p = random_cloud(3000, 11);
    PairList pairs;
    radius_pairs(p, r, &pairs, 1);
    const PairList expected = brute_force(p, r);
    EXPECT_EQ(pairs.first, expected.first) << "r = " << r;
    EXPECT_EQ(pairs.second, expected.second) << "r = " << r;
  }
}

TEST(Neighbours, RadiusIsInclusive) {
  const std::vector<Eigen::Vector3d> p = {{0, 0, 0}, {0.5, 0, 0}, {0.5, 0, 0}, {1.5, 0, 0}};
  PairList pairs;
  radius_pairs(p, 0.5, &pairs);
  EXPECT_EQ(pairs.first, (std::vector<std::uint32_t>{0, 0, 1}));
  EXPECT_EQ(pairs.second, (std::vector<std::uint32_t>{1, 2, 2}));
}

TEST(Neighbours, SameResultForAnyThreadCount) {
  const auto p = random_cloud(40000, 5);
  PairList one, many;
  radius_pairs(p, 0.04, &one, 1);
  radius_pairs(p, 0.04, &many, 7);
  EXPECT_GT(one.size(), 10000u);
  EXPECT_EQ(one.first, many.first);
  EXPECT_EQ(one.second, many.second);
  EXPECT_NE(one.version, 0u);
}

TEST(Neighbours, EmptyAndSinglePoint) {
  PairList pairs;
  radius_pairs({}, 1.0, &pairs);
  EXPECT_EQ(pairs.size(), 0u);
  radius_pairs({{1, 2, 3}}, 1.0, &pairs);
  EXPECT_EQ(pairs.size(), 0u);
}
