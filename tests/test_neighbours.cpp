// The FLANN radius pair list and the grid's plane normals against brute force.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <random>

#include "rqecal/neighbours.hpp"
#include "rqecal/planes.hpp"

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

// Points on two tilted planes (with noise), a line and a few strays: the grid's normals against
// each point's principal axes over every other point within the radius.
TEST(Planes, NormalsMatchBruteForce) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> noise(0, 0.002);
  const Eigen::Vector3d n1 = Eigen::Vector3d(0.2, -0.1, 1).normalized();
  const Eigen::Vector3d n2 = Eigen::Vector3d(1, 0.3, 0.1).normalized();
  std::vector<Eigen::Vector3d> p;
  for (int i = 0; i < 1500; ++i) {
    const Eigen::Vector3d a(u(rng), u(rng), u(rng));
    p.push_back(a - n1 * n1.dot(a) + noise(rng) * n1);
    p.push_back(a - n2 * n2.dot(a) + noise(rng) * n2 + Eigen::Vector3d(3, 0, 0));
  }
  for (int i = 0; i < 200; ++i) p.emplace_back(-3 + 0.01 * i, 2, 2);  // a line: no normal
  for (int i = 0; i < 20; ++i) p.emplace_back(10 + u(rng), 10 + u(rng), 10 + u(rng));  // strays
  for (int i = 0; i < 400; ++i) {  // a thick slab: some points between the ramp's ends
    const double thickness = 0.01 + 0.03 * (u(rng) + 1);
    p.emplace_back(-5 + 0.5 * u(rng), -5 + 0.5 * u(rng), -5 + thickness * u(rng));
  }
  const double r = 0.25;
  PlaneOptions options;
  options.flatness = 0.1;
  const std::vector<SurfaceNormal> got = plane_normals(p, r, options);
  ASSERT_EQ(got.size(), p.size());
  std::size_t with_normal = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    std::vector<Eigen::Vector3d> d;
    for (std::size_t j = 0; j < p.size(); ++j) {
      if (j != i && (p[j] - p[i]).norm() <= r) d.push_back(p[j] - p[i]);
    }
    Eigen::Vector3d want = Eigen::Vector3d::Zero();
    if (d.size() >= 5) {
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      for (const auto& v : d) mean += v / static_cast<double>(d.size());
      Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
      for (const auto& v : d) {
        C += (v - mean) * (v - mean).transpose() / static_cast<double>(d.size());
      }
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(C);
      const Eigen::Vector3d l = solver.eigenvalues();
      if (l(1) >= 0.01 * l(2) && l(0) <= 0.1 * l(1)) want = solver.eigenvectors().col(0);
    }
    SCOPED_TRACE(testing::Message() << "point " << i);
    ASSERT_EQ(got[i].normal.isZero(0), want.isZero(0));
    ASSERT_EQ(got[i].weight, want.isZero(0) ? 0 : 1);  // a step: softness 1
    if (want.isZero(0)) continue;
    ++with_normal;
    EXPECT_GT(std::abs(got[i].normal.dot(want)), 1 - 1e-9);
    EXPECT_NEAR(got[i].normal.norm(), 1, 1e-12);
  }
  EXPECT_GT(with_normal, 2800u);  // the planes' points, less a few at their edges
  for (std::size_t i = 0; i < 1500; ++i) {
    EXPECT_GT(std::abs(got[2 * i].normal.dot(n1)), 0.99);
    EXPECT_GT(std::abs(got[2 * i + 1].normal.dot(n2)), 0.99);
  }
  // A ramp: weight 1 up to flatness / 2, 0 from flatness x 2, log-linear between.
  PlaneOptions ramp = options;
  ramp.softness = 2;
  const std::vector<SurfaceNormal> soft = plane_normals(p, r, ramp);
  std::size_t blended = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    std::vector<Eigen::Vector3d> d;
    for (std::size_t j = 0; j < p.size(); ++j) {
      if (j != i && (p[j] - p[i]).norm() <= r) d.push_back(p[j] - p[i]);
    }
    double want = 0;
    if (d.size() >= 5) {
      Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      for (const auto& v : d) mean += v / static_cast<double>(d.size());
      for (const auto& v : d) {
        C += (v - mean) * (v - mean).transpose() / static_cast<double>(d.size());
      }
      const Eigen::Vector3d l = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(C).eigenvalues();
      const double ratio = l(0) / l(1);
      if (l(1) >= 0.01 * l(2) && ratio <= 0.2) {
        want = ratio <= 0.05 ? 1 : std::log(0.2 / ratio) / std::log(4.0);
      }
    }
    SCOPED_TRACE(testing::Message() << "point " << i);
    EXPECT_NEAR(soft[i].weight, want, 1e-9);
    EXPECT_EQ(soft[i].normal.isZero(0), want == 0);
    blended += want > 0 && want < 1;
  }
  EXPECT_GT(blended, 0u);
  PlaneOptions floors;
  floors.max_tilt = deg2rad(30);  // n1 is 13 deg from vertical, n2 84 deg
  const std::vector<SurfaceNormal> level = plane_normals(p, r, floors);
  EXPECT_FALSE(level[0].normal.isZero(0));
  EXPECT_TRUE(level[1].normal.isZero(0));
}

// A crowded plane, where the neighbours are sampled (every m-th point): normals within 1 degree
// of the plane's at 99 % of the points, within 5 at all that have one (the patch's edges and
// corners have few neighbours; a corner point may have too few for a normal).
TEST(Planes, CrowdedCloudsAreSampled) {
  std::mt19937 rng(6);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> noise(0, 0.002);
  const Eigen::Vector3d n = Eigen::Vector3d(0.3, 1, -0.2).normalized();
  std::vector<Eigen::Vector3d> p;
  for (int i = 0; i < 20000; ++i) {  // ~1,600 points in a block of 0.75 m
    const Eigen::Vector3d a(u(rng), u(rng), u(rng));
    p.push_back(a - n * n.dot(a) + noise(rng) * n);
  }
  std::vector<Eigen::Vector3d> got;
  for (const SurfaceNormal& s : plane_normals(p, 0.25)) got.push_back(s.normal);
  std::size_t within_1 = 0, none = 0;
  for (const Eigen::Vector3d& g : got) {
    if (g.isZero(0)) {
      ++none;
      continue;
    }
    EXPECT_GT(std::abs(g.dot(n)), std::cos(deg2rad(5)));
    within_1 += std::abs(g.dot(n)) > std::cos(deg2rad(1));
  }
  EXPECT_LT(none, 20u);
  EXPECT_GT(within_1, 0.99 * static_cast<double>(got.size()));
}
