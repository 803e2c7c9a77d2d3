// The cost on every backend against a brute-force O(M^2) sum, and the backends against each
// other. OpenCL runs on PoCL in CI: a missing device is a failure, not a skip.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "rqecal/cost.hpp"
#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/simulate.hpp"

using namespace rqecal;

namespace {

struct Brute {
  double pair_sum = 0, self_sum = 0, weight_sum = 0;
  std::uint64_t pairs = 0;
};

// Every i <= j with the textbook Gaussian: Eigen's inverse and determinant.
Brute brute_force(const WorldCloud& cloud, double r, double sigma, std::uint32_t min_gap = 0,
                  bool taper = false) {
  auto full = [](const SymMat3& c) {
    Eigen::Matrix3d S;
    S << c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5];
    return S;
  };
  Brute b;
  const double two_pi = 2 * kPi;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    for (std::size_t j = i; j < cloud.size(); ++j) {
      const Eigen::Vector3d d = cloud.p_G[i] - cloud.p_G[j];
      if (d.norm() > r) continue;
      const auto gap =
          std::abs(static_cast<long>(cloud.scan[i]) - static_cast<long>(cloud.scan[j]));
      if (gap < static_cast<long>(min_gap)) continue;
      const Eigen::Matrix3d S =
          full(cloud.cov[i]) + full(cloud.cov[j]) + 2 * sigma * sigma * Eigen::Matrix3d::Identity();
      const double N = std::exp(-0.5 * d.dot(S.inverse() * d)) /
                       std::sqrt(two_pi * two_pi * two_pi * S.determinant());
      if (i == j) {
        b.self_sum += N;
      } else {
        const double w = taper ? std::pow(1 - (d.norm() / r) * (d.norm() / r), 2) : 1.0;
        b.pair_sum += w * N;
        b.weight_sum += w;
        ++b.pairs;
      }
    }
  }
  return b;
}

WorldCloud random_cloud(std::size_t n, bool with_covariance, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> g(0, 1);
  WorldCloud cloud;
  for (std::size_t i = 0; i < n; ++i) {
    cloud.p_G.emplace_back(u(rng), u(rng), 0.2 * u(rng));
    if (with_covariance) {
      Eigen::Matrix3d A;
      A << g(rng), g(rng), g(rng), g(rng), g(rng), g(rng), g(rng), g(rng), g(rng);
      const Eigen::Matrix3d S = 1e-4 * A * A.transpose();  // SPD, up to ~1 cm
      cloud.cov.push_back({S(0, 0), S(0, 1), S(0, 2), S(1, 1), S(1, 2), S(2, 2)});
    } else {
      cloud.cov.push_back({0, 0, 0, 0, 0, 0});
    }
    cloud.scan.push_back(static_cast<std::uint32_t>(i / 50));
  }
  return cloud;
}

// A wall and a floor seen by a sensor that moves along x and rolls a little.
struct Scene {
  LidarLog log;
  Trajectory trajectory;
};

Scene corridor_scene(int scans, int beams) {
  Scene s;
  std::vector<Pose> poses;
  for (int k = 0; k <= 100; ++k) {
    Pose p;
    p.stamp = 0.01 * k * scans;
    p.t_G_C = {0.05 * k, 0.1 * std::sin(0.3 * k), 0.02 * k};
    p.q_G_C = Eigen::Quaterniond(rotation_from_rpy(0.2 * std::sin(0.1 * k), 0.1, 0.05 * k));
    poses.push_back(p);
  }
  s.trajectory = Trajectory(poses);
  for (int k = 0; k < scans; ++k) {
    std::vector<Eigen::Vector3d> pts;
    for (int b = 0; b < beams; ++b) {
      const double a = -2 + 4.0 * b / beams;
      const double r = 1.5 + 0.5 * std::cos(3 * a) + 0.1 * std::sin(17.0 * k + b);
      pts.emplace_back(r * std::cos(a), r * std::sin(a), 0);
    }
    s.log.add(0.01 * k + 0.003, pts);
  }
  return s;
}

class Backends : public ::testing::TestWithParam<std::string> {
 protected:
  std::unique_ptr<CostBackend> backend() { return make_backend(GetParam()); }
};

}  // namespace

TEST_P(Backends, MatchesBruteForceWithoutCovariance) {
  const WorldCloud cloud = random_cloud(1500, false, 1);
  PairList pairs;
  radius_pairs(cloud.p_G, 0.08, &pairs);
  const KernelSums got = backend()->sum(cloud, pairs, {0.08, 0.02});
  const Brute want = brute_force(cloud, 0.08, 0.02);
  EXPECT_EQ(got.pairs, want.pairs);
  EXPECT_GT(got.pairs, 1000u);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
  EXPECT_NEAR(got.self_sum, want.self_sum, 1e-11 * want.self_sum);
}

TEST_P(Backends, MatchesBruteForceWithCovariance) {
  const WorldCloud cloud = random_cloud(1200, true, 2);
  PairList pairs;
  radius_pairs(cloud.p_G, 0.1, &pairs);
  const KernelSums got = backend()->sum(cloud, pairs, {0.1, 0.03});
  const Brute want = brute_force(cloud, 0.1, 0.03);
  EXPECT_EQ(got.pairs, want.pairs);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
  EXPECT_NEAR(got.self_sum, want.self_sum, 1e-11 * want.self_sum);
}

TEST_P(Backends, ScanGapKeepsOnlyPairsOfDistantScans) {
  const WorldCloud cloud = random_cloud(1500, true, 6);  // 50 points per scan
  PairList pairs;
  radius_pairs(cloud.p_G, 0.1, &pairs);
  const KernelSums got = backend()->sum(cloud, pairs, {0.1, 0.03, 3});
  const Brute want = brute_force(cloud, 0.1, 0.03, 3);
  const Brute all = brute_force(cloud, 0.1, 0.03);
  EXPECT_EQ(got.pairs, want.pairs);
  EXPECT_LT(want.pairs, all.pairs);
  EXPECT_GT(want.pairs, 100u);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
  EXPECT_EQ(got.self_sum, 0.0);
}

TEST_P(Backends, TaperWeightsEachPairAndSumsTheWeights) {
  const WorldCloud cloud = random_cloud(1500, true, 7);
  PairList pairs;
  radius_pairs(cloud.p_G, 0.1, &pairs);
  const KernelSums got = backend()->sum(cloud, pairs, {0.1, 0.03, 3, true});
  const Brute want = brute_force(cloud, 0.1, 0.03, 3, true);
  const Brute hard = brute_force(cloud, 0.1, 0.03, 3);
  EXPECT_EQ(got.pairs, want.pairs);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
  EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-11 * want.weight_sum);
  EXPECT_LT(want.weight_sum, 0.9 * static_cast<double>(want.pairs));  // weights are below 1
  EXPECT_LT(want.pair_sum, hard.pair_sum);
  const KernelSums untapered = backend()->sum(cloud, pairs, {0.1, 0.03, 3});
  EXPECT_EQ(untapered.weight_sum, static_cast<double>(untapered.pairs));
}

// Each point's weighted mean over its partners, averaged over points with a partner, by brute
// force: the sum of S / (W + floor) over points, and in *used the sum of W / (W + floor).
double brute_point_mean(const WorldCloud& cloud, double r, double sigma, std::uint32_t min_gap,
                        bool taper, double floor, double* used) {
  double total = 0;
  *used = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    double sum = 0, weight = 0;
    for (std::size_t j = 0; j < cloud.size(); ++j) {
      const Eigen::Vector3d d = cloud.p_G[i] - cloud.p_G[j];
      const auto gap =
          std::abs(static_cast<long>(cloud.scan[i]) - static_cast<long>(cloud.scan[j]));
      if (j == i || d.norm() > r || gap < static_cast<long>(min_gap)) continue;
      WorldCloud two;
      two.p_G = {cloud.p_G[i], cloud.p_G[j]};
      two.cov = {cloud.cov[i], cloud.cov[j]};
      two.scan = {0, 1};
      const double w = taper ? std::pow(1 - (d.norm() / r) * (d.norm() / r), 2) : 1.0;
      sum += w * brute_force(two, r, sigma, 1).pair_sum;
      weight += w;
    }
    if (weight > 0) {
      total += sum / (weight + floor);
      *used += weight / (weight + floor);
    }
  }
  return total;
}

// The per-point mean on the CPU, on the device grid and over the device's pair list (both ends'
// sums by atomics), with and without point covariances, the taper and the partner floor.
TEST(Cost, PointMeanMatchesBruteForce) {
  for (const bool with_covariance : {false, true}) {
    WorldCloud cloud = random_cloud(600, with_covariance, 8);
    for (auto& p : cloud.p_G) p = 0.6 * p;  // dense enough that most points have partners
    for (const bool taper : {false, true}) {
      for (const double floor : {0.0, 0.7}) {
        SCOPED_TRACE(testing::Message() << "covariance " << with_covariance << " taper " << taper
                                        << " floor " << floor);
        double used = 0;
        const double want = brute_point_mean(cloud, 0.1, 0.03, 3, taper, floor, &used);
        ASSERT_GT(used, 300 * (floor > 0 ? 0.5 : 1.0));
        KernelParams params{0.1, 0.03, 3, taper, true};
        params.partner_floor = floor;
        PairList pairs;
        radius_pairs(cloud.p_G, 0.1, &pairs);
        const KernelSums cpu = make_cpu_backend()->sum(cloud, pairs, params);
        auto opencl = make_opencl_backend();
        const KernelSums grid = opencl->grid_sum(cloud, params);
        const KernelSums list = opencl->sum(cloud, pairs, params);
        for (const KernelSums& got : {cpu, grid, list}) {
          EXPECT_NEAR(got.pair_sum, want, 1e-11 * want);
          if (floor == 0) {
            EXPECT_EQ(got.weight_sum, used);  // the points with a partner, counted
          } else {
            EXPECT_NEAR(got.weight_sum, used, 1e-11 * used);
          }
          EXPECT_EQ(got.pairs, cpu.pairs);
        }
      }
    }
  }
  EXPECT_EQ(cost_kind_from_name("point-mean"), CostKind::kPointMean);
}

// A point whose only partner leaves the radius: without a floor the mean cost steps (two points
// stop counting), with one it moves by no more than the pair's vanishing taper weight.
TEST(Cost, PartnerFloorMakesThePointMeanContinuous) {
  const double r = 0.1, sigma = 0.03;
  WorldCloud cloud = random_cloud(600, false, 8);
  for (auto& p : cloud.p_G) p = 0.6 * p;
  // A lone pair far from the rest, 1e-4 r inside the radius: its taper weight is ~4e-8.
  cloud.p_G.push_back({5, 5, 5});
  cloud.p_G.push_back({5 + r * (1 - 1e-4), 5, 5});
  cloud.cov.resize(cloud.p_G.size(), SymMat3{0, 0, 0, 0, 0, 0});
  cloud.scan.push_back(0);
  cloud.scan.push_back(100);
  auto opencl = make_opencl_backend();
  const auto cost = [&](double floor) {
    KernelParams params{r, sigma, 3, true, true};
    params.partner_floor = floor;
    const KernelSums s = opencl->grid_sum(cloud, params);
    return -s.pair_sum / s.weight_sum;
  };
  for (const double floor : {0.0, 1.0}) {
    const double inside = cost(floor);
    cloud.p_G.back().x() += 2e-4 * r;  // 1e-4 r outside
    const double outside = cost(floor);
    cloud.p_G.back().x() -= 2e-4 * r;
    SCOPED_TRACE(testing::Message()
                 << "floor " << floor << " inside " << inside << " outside " << outside);
    if (floor == 0) {
      EXPECT_GT(std::abs(outside - inside), 1e-3 * std::abs(inside));
    } else {
      EXPECT_LT(std::abs(outside - inside), 1e-8 * std::abs(inside));
    }
  }
}

// The plane kernel (KernelParams::metric): points with a normal n count (n . d)^2, the others
// |d|^2, against a brute force written from the normals; with every metric I it is the
// isotropic kernel. The paper's sum (self terms too) and the per-point mean, on the CPU and on
// the device grid and over the device's pair list.
TEST(Cost, PlaneKernelMatchesBruteForce) {
  const double r = 0.1, sigma = 0.03;
  WorldCloud cloud = random_cloud(600, false, 9);
  for (auto& p : cloud.p_G) p = 0.6 * p;
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> normal(cloud.size(), Eigen::Vector3d::Zero());
  std::vector<double> flat(cloud.size(), 0);  // the plane's weight (PlaneOptions::softness)
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    if (i % 3 == 0) continue;  // a third keep the isotropic kernel
    normal[i] = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    flat[i] = i % 3 == 1 ? 1 : u(rng);  // and a third blend the two
  }
  const double peak = std::pow(2 * kPi * 2 * sigma * sigma, -1.5);
  const auto across = [&](std::size_t i, const Eigen::Vector3d& d) {
    return flat[i] * std::pow(normal[i].dot(d), 2) + (1 - flat[i]) * d.squaredNorm();
  };
  for (const bool per_point : {false, true}) {
    double pair_sum = 0, used = 0;
    std::vector<double> sum(cloud.size(), 0), weight(cloud.size(), 0);
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      for (std::size_t j = i + 1; j < cloud.size(); ++j) {
        const Eigen::Vector3d d = cloud.p_G[i] - cloud.p_G[j];
        if (d.norm() > r) continue;
        if (per_point && std::abs(static_cast<long>(cloud.scan[i]) - cloud.scan[j]) < 3) continue;
        const double w = per_point ? std::pow(1 - d.squaredNorm() / (r * r), 2) : 1;
        const double term =
            w * peak * std::exp(-(across(i, d) + across(j, d)) / (8 * sigma * sigma));
        pair_sum += term;
        sum[i] += term;
        sum[j] += term;
        weight[i] += w;
        weight[j] += w;
      }
    }
    if (per_point) {
      pair_sum = 0;
      for (std::size_t i = 0; i < cloud.size(); ++i) {
        if (weight[i] == 0) continue;
        pair_sum += sum[i] / (weight[i] + 1);
        used += weight[i] / (weight[i] + 1);
      }
    }
    WorldCloud metric = cloud;
    WorldCloud identity = cloud;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      // The metric a n n^T + (1 - a) I as (sqrt(a) n, 1 - a).
      const Eigen::Vector3d n = std::sqrt(flat[i]) * normal[i];
      metric.cov[i] = SymMat3{n.x(), n.y(), n.z(), 1 - flat[i], 0, 0};
      identity.cov[i] = {0, 0, 0, 1, 0, 0};
    }
    metric.zero_covariance = identity.zero_covariance = false;
    KernelParams params{r, sigma, per_point ? 3u : 0u, per_point, per_point};
    params.partner_floor = 1;
    params.metric = true;
    PairList pairs;
    radius_pairs(cloud.p_G, r, &pairs);
    auto opencl = make_opencl_backend();
    const KernelSums cpu = make_cpu_backend()->sum(metric, pairs, params);
    const KernelSums grid = opencl->grid_sum(metric, params);
    const KernelSums list = opencl->sum(metric, pairs, params);
    for (const KernelSums& got : {cpu, grid, list}) {
      SCOPED_TRACE(testing::Message() << "per point " << per_point);
      EXPECT_NEAR(got.pair_sum, pair_sum, 1e-11 * pair_sum);
      if (per_point) {
        EXPECT_NEAR(got.weight_sum, used, 1e-11 * used);
      } else {
        EXPECT_NEAR(got.self_sum, peak * static_cast<double>(cloud.size()), 1e-9 * peak);
      }
    }
    // Every metric I: the isotropic kernel's bits on the device, its value on the CPU.
    KernelParams iso = params;
    iso.metric = false;
    const KernelSums want = opencl->grid_sum(cloud, iso);
    const KernelSums got = opencl->grid_sum(identity, params);
    EXPECT_EQ(got.pair_sum, want.pair_sum);
    EXPECT_EQ(got.pairs, want.pairs);
    const KernelSums cpu_identity = make_cpu_backend()->sum(identity, pairs, params);
    EXPECT_NEAR(cpu_identity.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
  }
}

// CostOptions::plane_normal_radius and plane_flatness_radius: the plane kernel's normals come
// from the neighbours within the one, and which returns have one from the flatness test within
// the other. CostFunction on the device against the cloud projected here, its normals found at
// those radii and the CPU backend's sum over a FLANN pair list.
TEST(Cost, PlaneNormalsComeFromTheirOwnRadius) {
  const Scene scene = corridor_scene(60, 300);
  CostOptions options;
  options.kind = CostKind::kPointMean;
  options.taper = true;
  options.radius = 0.15;
  options.plane_kernel = true;
  options.plane_flatness = 0.3;
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.0, 0.0};
  WorldCloud cloud;
  project(scene.log, scene.trajectory, c, Matrix6d::Zero(), &cloud);
  cloud.zero_covariance = false;
  PairList pairs;
  radius_pairs(cloud.p_G, 0.15, &pairs);
  KernelParams params;
  params.radius = 0.15;
  params.sigma = options.sigma;
  params.min_scan_gap = options.min_scan_gap;
  params.taper = params.per_point = params.metric = true;
  params.partner_floor = options.partner_floor;
  PlaneOptions any = plane_options(options);
  any.flatness = 1;
  const auto want = [&](double normal_radius, double flatness_radius) {
    const auto test = plane_normals(cloud.p_G, flatness_radius, plane_options(options));
    const auto direction = plane_normals(cloud.p_G, normal_radius, any);
    std::size_t planes = 0;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      SurfaceNormal s;
      if (test[i].weight > 0 && direction[i].weight > 0) s = {direction[i].normal, 1};
      cloud.cov[i] = plane_metric(s);
      planes += s.weight > 0;
    }
    EXPECT_GT(planes, cloud.size() / 4);
    const KernelSums sums = make_cpu_backend()->sum(cloud, pairs, params);
    return -sums.pair_sum / sums.weight_sum;
  };
  const auto got = [&](double normal_radius, double flatness_radius) {
    CostOptions o = options;
    o.plane_normal_radius = normal_radius;
    o.plane_flatness_radius = flatness_radius;
    return CostFunction(scene.log, scene.trajectory, o, make_opencl_backend()).evaluate(c).cost;
  };
  const double narrow = want(0.15, 0.15);
  EXPECT_NEAR(got(0, 0), narrow, 1e-9 * std::abs(narrow));
  for (const auto& [normal, flatness] : {std::pair{0.3, 0.0}, {0.0, 0.3}, {0.3, 0.2}}) {
    SCOPED_TRACE(testing::Message() << "normals within " << normal << ", flatness " << flatness);
    const double expected = want(normal > 0 ? normal : 0.15, flatness > 0 ? flatness
                                                             : normal > 0 ? normal
                                                                          : 0.15);
    EXPECT_NEAR(got(normal, flatness), expected, 1e-9 * std::abs(expected));
    EXPECT_GT(std::abs(expected - narrow), 1e-6 * std::abs(narrow));  // other normals
  }
  options.plane_normal_radius = -0.1;
  EXPECT_THROW(CostFunction(scene.log, scene.trajectory, options, make_opencl_backend()), Error);
}

TEST_P(Backends, SinglePointKnownAnswer) {
  WorldCloud cloud;
  cloud.p_G = {{1, 2, 3}};
  cloud.cov = {{0, 0, 0, 0, 0, 0}};
  cloud.scan = {0};
  const double sigma = 0.05;
  const KernelSums s = backend()->sum(cloud, PairList{}, {0.15, sigma});
  // N(0; 2 sigma^2 I) = (2 pi 2 sigma^2)^(-3/2)
  EXPECT_NEAR(s.self_sum, std::pow(2 * kPi * 2 * sigma * sigma, -1.5), 1e-12);
  EXPECT_EQ(s.pairs, 0u);
}

TEST_P(Backends, CandidatesBeyondTheRadiusAreSkipped) {
  const WorldCloud cloud = random_cloud(800, true, 4);
  PairList exact, wide;
  radius_pairs(cloud.p_G, 0.07, &exact);
  radius_pairs(cloud.p_G, 0.12, &wide);
  ASSERT_GT(wide.size(), exact.size());
  const KernelSums a = backend()->sum(cloud, exact, {0.07, 0.03});
  const KernelSums b = backend()->sum(cloud, wide, {0.07, 0.03});
  EXPECT_EQ(a.pairs, b.pairs);
  EXPECT_NEAR(a.pair_sum, b.pair_sum, 1e-13 * a.pair_sum);
}

TEST_P(Backends, CostFunctionEntropyAndSkinAreExact) {
  const Scene scene = corridor_scene(40, 200);
  CostOptions options;
  options.sigma = 0.05;
  options.radius = 0.15;
  options.pose_sigma_pos = 0.01;
  options.pose_sigma_rot = deg2rad(0.2);
  options.device_grid = false;  // the skin belongs to the host's pair list
  CostFunction plain(scene.log, scene.trajectory, options, backend());
  CostFunction skinned(scene.log, scene.trajectory, options, backend());
  skinned.set_skin(0.1);
  Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.2, 0.0};
  for (int step = 0; step < 6; ++step) {
    c.x += 0.004;
    c.yaw += 0.001;
    const CostEvaluation a = plain.evaluate(c);
    const CostEvaluation b = skinned.evaluate(c);
    EXPECT_EQ(a.pairs, b.pairs);
    EXPECT_NEAR(a.cost, b.cost, 1e-12 * std::abs(a.cost));
    const double m = static_cast<double>(a.points);
    const Brute want = brute_force(plain.cloud(), 0.15, 0.05);
    EXPECT_NEAR(a.entropy, -std::log((2 * want.pair_sum + want.self_sum) / (m * m)), 1e-11);
    EXPECT_NEAR(a.sum, want.pair_sum + want.self_sum, 1e-11 * a.sum);
  }
  EXPECT_LT(skinned.neighbour_searches(), plain.neighbour_searches());
}

TEST_P(Backends, SameBitsOnEveryRun) {
  const Scene scene = corridor_scene(60, 300);
  CostOptions options;
  options.radius = 0.2;
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.0, 0.0};
  CostFunction first(scene.log, scene.trajectory, options, backend());
  CostFunction second(scene.log, scene.trajectory, options, backend());
  const double a = first.evaluate(c).cost, b = first.evaluate(c).cost, d = second.evaluate(c).cost;
  EXPECT_EQ(a, b);
  EXPECT_EQ(a, d);
}

INSTANTIATE_TEST_SUITE_P(AllBackends, Backends, ::testing::Values("cpu", "opencl"),
                         [](const auto& info) { return info.param; });

TEST(OpenCl, AgreesWithReferenceOnALargerScene) {
  const Scene scene = corridor_scene(120, 300);
  CostOptions options;
  options.radius = 0.15;
  options.pose_sigma_pos = 0.02;
  options.pose_sigma_rot = deg2rad(0.5);
  CostFunction cpu(scene.log, scene.trajectory, options, make_cpu_backend());
  CostFunction gpu(scene.log, scene.trajectory, options, make_opencl_backend());
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.1, 0.002};
  const CostEvaluation a = cpu.evaluate(c), b = gpu.evaluate(c);
  EXPECT_GT(a.pairs, 100000u) << a.pairs << " pairs, " << a.points << " points";
  EXPECT_EQ(a.pairs, b.pairs);
  EXPECT_NEAR(a.cost, b.cost, 1e-9 * std::abs(a.cost));
  EXPECT_NEAR(a.entropy, b.entropy, 1e-9 * std::abs(a.entropy));
}

TEST(OpenCl, DeviceGridMatchesBruteForce) {
  for (const bool with_covariance : {false, true}) {
    WorldCloud cloud = random_cloud(2000, with_covariance, 9);
    for (auto& p : cloud.p_G) p = 3.0 * p - Eigen::Vector3d(1.5, 1.5, 10);  // many cells, < 0
    // And a dense clump, so that rows are both shorter and longer than the kernel reads whole.
    const WorldCloud clump = random_cloud(700, with_covariance, 10);
    for (std::size_t i = 0; i < clump.size(); ++i) {
      cloud.p_G.push_back(0.3 * clump.p_G[i] - Eigen::Vector3d(0.1, 0.1, 10));
      cloud.cov.push_back(clump.cov[i]);
      cloud.scan.push_back(clump.scan[i] + 40);
    }
    cloud.p_G.push_back(cloud.p_G[5]);  // a duplicate point
    cloud.cov.push_back(cloud.cov[5]);
    cloud.scan.push_back(cloud.scan.back() + 1);
    auto backend = make_opencl_backend();
    ASSERT_TRUE(backend->has_device_grid());
    const KernelSums got = backend->grid_sum(cloud, {0.2, 0.04});
    const Brute want = brute_force(cloud, 0.2, 0.04);
    EXPECT_EQ(got.pairs, want.pairs);
    EXPECT_GT(got.pairs, 1000u);
    EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
    EXPECT_NEAR(got.self_sum, want.self_sum, 1e-11 * want.self_sum);
    EXPECT_EQ(backend->grid_sum(cloud, {0.2, 0.04}).pair_sum, got.pair_sum);  // same bits
    const KernelSums gapped = backend->grid_sum(cloud, {0.2, 0.04, 2});
    const Brute want_gapped = brute_force(cloud, 0.2, 0.04, 2);
    EXPECT_EQ(gapped.pairs, want_gapped.pairs);
    EXPECT_NEAR(gapped.pair_sum, want_gapped.pair_sum, 1e-11 * want_gapped.pair_sum);
    EXPECT_EQ(gapped.self_sum, 0.0);
    EXPECT_EQ(gapped.weight_sum, static_cast<double>(gapped.pairs));
    const KernelSums tapered = backend->grid_sum(cloud, {0.2, 0.04, 2, true});
    const Brute want_tapered = brute_force(cloud, 0.2, 0.04, 2, true);
    EXPECT_EQ(tapered.pairs, want_tapered.pairs);
    EXPECT_NEAR(tapered.pair_sum, want_tapered.pair_sum, 1e-11 * want_tapered.pair_sum);
    EXPECT_NEAR(tapered.weight_sum, want_tapered.weight_sum, 1e-11 * want_tapered.weight_sum);
  }
  EXPECT_THROW(make_cpu_backend()->grid_sum(WorldCloud{}, {0.1, 0.1}), Error);
}

// In float (OpenClOptions::grid_float) the grid's pair maths run on coordinates relative to its
// corner, so a cloud far from the world origin (UTM-like, 5,000 km) keeps micrometre resolution.
// The oracle is brute force in double: every pair within r (1 - 1e-5) is found and none beyond
// r (1 + 1e-5), and each form's sums lie within a float's roundings of double's.
TEST(OpenCl, FloatGridMatchesBruteForceFarFromTheOrigin) {
  OpenClOptions single;
  single.grid_float = true;
  const Eigen::Vector3d far(350000, 5e6, 100);
  const double r = 0.2, sigma = 0.04;
  for (const bool with_covariance : {false, true}) {
    SCOPED_TRACE(testing::Message() << "covariance " << with_covariance);
    WorldCloud cloud = random_cloud(2000, with_covariance, 9);
    for (auto& p : cloud.p_G) p = 3.0 * p + far;
    const WorldCloud clump = random_cloud(700, with_covariance, 10);  // and a dense clump
    for (std::size_t i = 0; i < clump.size(); ++i) {
      cloud.p_G.push_back(0.3 * clump.p_G[i] + far);
      cloud.cov.push_back(clump.cov[i]);
      cloud.scan.push_back(clump.scan[i] + 40);
    }
    for (const std::uint32_t gap : {0u, 2u}) {
      for (const bool taper : {false, true}) {
        SCOPED_TRACE(testing::Message() << "gap " << gap << " taper " << taper);
        const KernelSums got = make_opencl_backend(single)->grid_sum(cloud, {r, sigma, gap, taper});
        const Brute want = brute_force(cloud, r, sigma, gap, taper);
        EXPECT_GE(got.pairs, brute_force(cloud, r * (1 - 1e-5), sigma, gap, taper).pairs);
        EXPECT_LE(got.pairs, brute_force(cloud, r * (1 + 1e-5), sigma, gap, taper).pairs);
        EXPECT_GT(got.pairs, 1000u);
        EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-6 * want.pair_sum);
        EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-6 * want.weight_sum);
        EXPECT_NEAR(got.self_sum, want.self_sum, 1e-6 * want.self_sum);
      }
    }
    // The per-point mean against the double grid (itself matched to brute force above).
    KernelParams per_point{r, sigma, 2, true, true};
    per_point.partner_floor = 1;
    const KernelSums got = make_opencl_backend(single)->grid_sum(cloud, per_point);
    const KernelSums want = make_opencl_backend()->grid_sum(cloud, per_point);
    EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-6 * want.pair_sum);
    EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-6 * want.weight_sum);
  }
}

// Float rounds a coordinate to the cloud's extent x 2^-24, so a float grid refuses clouds over
// 1 km, naming the option to use instead; double takes them.
TEST(OpenCl, FloatGridRefusesCloudsOverOneKilometre) {
  OpenClOptions single;
  single.grid_float = true;
  WorldCloud cloud = random_cloud(200, false, 3);
  cloud.p_G.back().x() += 1200;
  EXPECT_EQ(make_opencl_backend()->grid_sum(cloud, {0.2, 0.04}).pairs,
            brute_force(cloud, 0.2, 0.04).pairs);
  try {
    make_opencl_backend(single)->grid_sum(cloud, {0.2, 0.04});
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("use --precision double"), std::string::npos) << e.what();
  }
  cloud.p_G.back().x() -= 400;  // 800 m: taken
  EXPECT_EQ(make_opencl_backend(single)->grid_sum(cloud, {0.2, 0.04}).pairs,
            brute_force(cloud, 0.2, 0.04).pairs);
}

// The plane kernel's metric (n, w) in float, per pair and per point, against the double grid.
TEST(OpenCl, FloatGridMetricMatchesDouble) {
  OpenClOptions single;
  single.grid_float = true;
  WorldCloud cloud = random_cloud(3000, false, 23);
  std::mt19937 rng(8);
  std::normal_distribution<double> g(0, 1);
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    cloud.p_G[i] = 3.0 * cloud.p_G[i] + Eigen::Vector3d(-4e5, 6e6, 30);
    const Eigen::Vector3d n = 0.9 * Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    cloud.cov[i] =
        i % 3 == 0 ? SymMat3{0, 0, 0, 1, 0, 0} : SymMat3{n.x(), n.y(), n.z(), 0.19, 0, 0};
  }
  cloud.zero_covariance = false;
  for (const bool per_point : {false, true}) {
    KernelParams params{0.2, 0.04, 2, true, per_point};
    params.partner_floor = 1;
    params.metric = true;
    const KernelSums got = make_opencl_backend(single)->grid_sum(cloud, params);
    const KernelSums want = make_opencl_backend()->grid_sum(cloud, params);
    EXPECT_GT(want.pairs, 1000u);
    EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-6 * want.pair_sum) << "per point " << per_point;
    EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-6 * want.weight_sum);
  }
}

namespace {

// Two points of different scans d apart (along a unit direction), with one shared covariance or
// none: one pair for the Gaussian tests below.
WorldCloud two_points_apart(double d, bool with_covariance) {
  WorldCloud two;
  two.p_G = {{0.3, -0.2, 0.1}, {0.3 + 0.6 * d, -0.2 - 0.48 * d, 0.1 + 0.64 * d}};
  const SymMat3 c = with_covariance ? SymMat3{4e-4, 1e-4, -5e-5, 3e-4, 2e-5, 2e-4}
                                    : SymMat3{0, 0, 0, 0, 0, 0};
  two.cov = {c, c};
  two.scan = {0, 1};
  return two;
}

// The exact sums round each pair's Gaussian to a multiple of 2^-40 of the peak N(0; s2 I):
// half of that step.
double exact_sum_half_step(double s2) {
  return std::ldexp(0.5, -40) / std::sqrt(std::pow(2 * M_PI, 3) * s2 * s2 * s2);
}

}  // namespace

// The float exp and Gaussian, one pair at a time, from d = 0 to 3 sqrt(2) sigma (where the default
// radius ends), against std::exp: a few float roundings, 1e-6 relative, plus the sums' half-step.
TEST(OpenCl, FloatPairGaussianMatchesStdExp) {
  OpenClOptions single;
  single.grid_float = true;
  auto backend = make_opencl_backend(single);
  const double sigma = 0.04, r = 3 * std::sqrt(2.0) * sigma, s2 = 2 * sigma * sigma;
  const double half_step = exact_sum_half_step(s2);
  for (const bool with_covariance : {false, true}) {
    double worst = 0;
    for (int k = 0; k <= 200; ++k) {
      const double d = r * k / 200.0;
      const WorldCloud two = two_points_apart(d, with_covariance);
      const double want = brute_force(two, r, sigma).pair_sum;
      const KernelSums got = backend->grid_sum(two, {r, sigma});
      ASSERT_EQ(got.pairs, k < 200 ? 1u : got.pairs) << "d = " << d;
      if (got.pairs == 0) continue;
      worst = std::max(worst, std::abs(got.pair_sum - want) / (1e-6 * want + half_step));
    }
    EXPECT_LE(worst, 1.0) << (with_covariance ? "with" : "without") << " covariance";
  }
}

// In float the sums are still exact, so their bits do not depend on the points' order or the
// cells' size; a grid kept with a skin still finds the pairs within r, within float's rounding.
// (Its bits differ from a fresh grid's in the last places: the coordinates are relative to the
// corner of the grid's build.)
TEST(OpenCl, FloatGridIsTheSameBitsInAnyOrderAndExactWhileKept) {
  OpenClOptions single;
  single.grid_float = true;
  OpenClOptions single_half_cells = single;
  single_half_cells.grid_cell_reach = 2;
  const double r = 0.12, sigma = 0.03, skin = 0.02;
  WorldCloud cloud = random_cloud(3000, true, 31);
  for (auto& p : cloud.p_G) p = 2.0 * p + Eigen::Vector3d(7e5, -3e6, 12);
  WorldCloud shuffled = cloud;
  std::vector<std::size_t> order(cloud.size());
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), std::mt19937(8));
  for (std::size_t k = 0; k < order.size(); ++k) {
    shuffled.p_G[k] = cloud.p_G[order[k]];
    shuffled.cov[k] = cloud.cov[order[k]];
    shuffled.scan[k] = cloud.scan[order[k]];
  }
  for (KernelParams params : {KernelParams{r, sigma}, KernelParams{r, sigma, 2, true, true}}) {
    SCOPED_TRACE(testing::Message() << "per point " << params.per_point);
    auto backend = make_opencl_backend(single);
    const KernelSums plain = backend->grid_sum(cloud, params);
    ASSERT_GT(plain.pairs, 1000u);
    for (const KernelSums& other :
         {backend->grid_sum(cloud, params), make_opencl_backend(single)->grid_sum(shuffled, params),
          make_opencl_backend(single_half_cells)->grid_sum(shuffled, params)}) {
      EXPECT_EQ(other.pairs, plain.pairs);
      EXPECT_EQ(other.pair_sum, plain.pair_sum);
      EXPECT_EQ(other.weight_sum, plain.weight_sum);
      EXPECT_EQ(other.self_sum, plain.self_sum);
    }
  }
  KernelParams params{r, sigma, 2, true};
  params.skin = skin;
  auto kept = make_opencl_backend(single);
  EXPECT_TRUE(kept->grid_sum(cloud, params).searched);
  std::mt19937 rng(5);
  std::normal_distribution<double> g(0, 1);
  WorldCloud moved = cloud;
  for (std::size_t i = 0; i < moved.size(); ++i) {  // each to just inside skin / 2
    const Eigen::Vector3d dir(g(rng), g(rng), g(rng));
    moved.p_G[i] = cloud.p_G[i] + (0.4999 * skin) * dir.normalized();
  }
  const KernelSums got = kept->grid_sum(moved, params);
  const Brute want = brute_force(moved, r, sigma, 2, true);
  EXPECT_FALSE(got.searched);
  EXPECT_GE(got.pairs, brute_force(moved, r * (1 - 1e-5), sigma, 2, true).pairs);
  EXPECT_LE(got.pairs, brute_force(moved, r * (1 + 1e-5), sigma, 2, true).pairs);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-6 * want.pair_sum);
  EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-6 * want.weight_sum);
}

// A calibration's cost in float against double's: a few 1e-8 relative, and a pair in millions
// that rounds to the other side of the radius.
TEST(OpenCl, FloatGridCostIsCloseToDouble) {
  const Scene scene = corridor_scene(80, 300);
  CostOptions options;
  options.radius = 0.15;
  options.pose_sigma_pos = 0.02;
  OpenClOptions single;
  single.grid_float = true;
  CostFunction in_double(scene.log, scene.trajectory, options, make_opencl_backend());
  CostFunction in_float(scene.log, scene.trajectory, options, make_opencl_backend(single));
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.1, 0.002};
  const CostEvaluation a = in_double.evaluate(c), b = in_float.evaluate(c);
  EXPECT_NEAR(static_cast<double>(a.pairs), static_cast<double>(b.pairs), 1e-6 * a.pairs);
  EXPECT_NEAR(a.cost, b.cost, 1e-6 * std::abs(a.cost));
}

// The kernels' own exp (bounded argument, no special cases) against std::exp, one pair at a time,
// from d = 0 to a radius of 25 sigma (an exponent down to -156), on every kernel path: the
// grid's isotropic and covariance lanes and the pair list's scalar Gaussian.
// Each pair's Gaussian is rounded once to a multiple of 2^-40 of the peak N(0; 2 sigma^2 I) for
// the exact sums, so far out in the tail the error is that half-step, not relative.
TEST(OpenCl, EveryPairGaussianMatchesStdExpAcrossTheRadius) {
  auto backend = make_opencl_backend();
  const double sigma = 0.04, r = 25 * sigma, s2 = 2 * sigma * sigma;
  const double half_step = exact_sum_half_step(s2);
  for (const bool with_covariance : {false, true}) {
    double worst = 0;
    for (int k = 0; k <= 200; ++k) {
      const double d = r * k / 200.0;
      const WorldCloud two = two_points_apart(d, with_covariance);
      const double want = brute_force(two, r, sigma).pair_sum;
      PairList pair;
      radius_pairs(two.p_G, r, &pair);
      for (const KernelSums& got :
           {backend->grid_sum(two, {r, sigma}), backend->sum(two, pair, {r, sigma})}) {
        ASSERT_EQ(got.pairs, 1u) << "d = " << d;
        // The error in units of what is allowed: 1e-13 relative plus the rounding's half-step.
        worst = std::max(worst, std::abs(got.pair_sum - want) / (1e-13 * want + half_step));
      }
    }
    EXPECT_LE(worst, 1.0) << (with_covariance ? "with" : "without") << " covariance";
  }
}

// Points on the grid's cell faces, pairs a hair inside and outside the radius: the device grid
// prunes rows and cells by their distance to each point, so rounding at the faces must not drop
// a pair.
TEST(OpenCl, DeviceGridKeepsPairsAtCellFaces) {
  const double r = 0.1;
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> jitter(-1e-12, 1e-12);
  WorldCloud cloud;
  for (int z = 0; z < 3; ++z) {
    for (int y = 0; y < 9; ++y) {
      for (int x = 0; x < 9; ++x) {
        // Spacing r / 2, a fraction of the cell edge: many points sit on cell faces.
        cloud.p_G.emplace_back(0.5 * r * x + jitter(rng), 0.5 * r * y + jitter(rng),
                               0.5 * r * z + jitter(rng));
        cloud.cov.push_back({0, 0, 0, 0, 0, 0});
        cloud.scan.push_back(static_cast<std::uint32_t>(cloud.scan.size()));
      }
    }
  }
  const KernelSums got = make_opencl_backend()->grid_sum(cloud, {r, 0.03});
  const Brute want = brute_force(cloud, r, 0.03);
  EXPECT_EQ(got.pairs, want.pairs);
  EXPECT_GT(want.pairs, 2000u);
  EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
}

TEST(OpenCl, DeviceGridAndPairListAgree) {
  const Scene scene = corridor_scene(80, 300);
  CostOptions options;
  options.radius = 0.15;
  options.pose_sigma_pos = 0.02;
  CostFunction grid(scene.log, scene.trajectory, options, make_opencl_backend());
  options.device_grid = false;
  CostFunction list(scene.log, scene.trajectory, options, make_opencl_backend());
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.1, 0.002};
  const CostEvaluation a = grid.evaluate(c), b = list.evaluate(c);
  EXPECT_EQ(a.pairs, b.pairs);
  EXPECT_NEAR(a.cost, b.cost, 1e-12 * std::abs(a.cost));
  EXPECT_EQ(grid.neighbour_searches(), 1u);  // the device grid's build
  EXPECT_EQ(list.neighbour_searches(), 1u);
}

// A grid built with a skin is kept while no point has moved more than half the skin, and still
// finds exactly the pairs within the radius: points moved up to that far, brute force as oracle.
TEST(OpenCl, DeviceGridWithSkinIsExactWhileKept) {
  const double r = 0.2, skin = 0.04;
  WorldCloud cloud = random_cloud(3000, true, 21);
  for (auto& p : cloud.p_G) p = 3.0 * p;
  const WorldCloud built = cloud;
  auto backend = make_opencl_backend();
  KernelParams params{r, 0.04, 2, true};
  params.skin = skin;
  EXPECT_TRUE(backend->grid_sum(cloud, params).searched);
  std::mt19937 rng(5);
  std::normal_distribution<double> g(0, 1);
  for (int step = 1; step <= 3; ++step) {
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      // Each point moves to just inside skin / 2 from where the grid was built.
      const Eigen::Vector3d dir(g(rng), g(rng), g(rng));
      cloud.p_G[i] = built.p_G[i] + (0.4999 * skin) * dir.normalized();
    }
    const KernelSums got = backend->grid_sum(cloud, params);
    const Brute want = brute_force(cloud, r, 0.04, 2, true);
    EXPECT_FALSE(got.searched) << "step " << step;
    EXPECT_EQ(got.pairs, want.pairs);
    EXPECT_NEAR(got.pair_sum, want.pair_sum, 1e-11 * want.pair_sum);
    EXPECT_NEAR(got.weight_sum, want.weight_sum, 1e-11 * want.weight_sum);
    KernelParams per_point = params;
    per_point.per_point = true;
    PairList pairs;
    radius_pairs(cloud.p_G, r, &pairs);
    const KernelSums mean = backend->grid_sum(cloud, per_point);
    const KernelSums want_mean = make_cpu_backend()->sum(cloud, pairs, per_point);
    EXPECT_FALSE(mean.searched);
    EXPECT_EQ(mean.pairs, want_mean.pairs);
    EXPECT_NEAR(mean.pair_sum, want_mean.pair_sum, 1e-11 * want_mean.pair_sum);
  }
  cloud.p_G[17] = built.p_G[17] + Eigen::Vector3d(0.51 * skin, 0, 0);  // one point too far
  const KernelSums rebuilt = backend->grid_sum(cloud, params);
  EXPECT_TRUE(rebuilt.searched);
  EXPECT_EQ(rebuilt.pairs, brute_force(cloud, r, 0.04, 2, true).pairs);
  params.skin = 0;
  EXPECT_TRUE(backend->grid_sum(cloud, params).searched);  // no skin: built every time
  EXPECT_TRUE(backend->grid_sum(cloud, params).searched);
}

// A tagged metric (WorldCloud::cov_tag) is gathered and uploaded once while the grid is kept: the
// sums are those of a backend that sees the cloud afresh, after the points move, after a new
// metric under a new tag, after a pair list's upload in between, and after a rebuild.
TEST(OpenCl, DeviceGridHoldsTaggedCovariances) {
  const double r = 0.2, skin = 0.04;
  WorldCloud cloud = random_cloud(3000, false, 23);
  for (auto& p : cloud.p_G) p = 3.0 * p;
  std::mt19937 rng(8);
  std::normal_distribution<double> g(0, 1);
  const auto metric = [&](WorldCloud* c, std::uint64_t tag) {
    for (std::size_t i = 0; i < c->size(); ++i) {
      const Eigen::Vector3d n = 0.9 * Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
      c->cov[i] = i % 3 == 0 ? SymMat3{0, 0, 0, 1, 0, 0} : SymMat3{n.x(), n.y(), n.z(), 0.19, 0, 0};
    }
    c->zero_covariance = false;
    c->cov_tag = tag;
  };
  metric(&cloud, 1);
  const WorldCloud built = cloud;
  for (const bool per_point : {false, true}) {
    SCOPED_TRACE(testing::Message() << "per point " << per_point);
    auto backend = make_opencl_backend();
    KernelParams params{r, 0.04, 2, true, per_point};
    params.partner_floor = 1;
    params.metric = true;
    params.skin = skin;
    const auto afresh = [&](const WorldCloud& c) {
      return make_opencl_backend()->grid_sum(c, params).pair_sum;
    };
    const double first = backend->grid_sum(cloud, params).pair_sum;
    EXPECT_EQ(first, afresh(cloud));
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      cloud.p_G[i] =
          built.p_G[i] + 0.4 * skin * Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    }
    const KernelSums moved = backend->grid_sum(cloud, params);  // the metric held
    EXPECT_FALSE(moved.searched);
    EXPECT_NE(moved.pair_sum, first);
    EXPECT_EQ(moved.pair_sum, afresh(cloud));
    metric(&cloud, 2);
    EXPECT_EQ(backend->grid_sum(cloud, params).pair_sum, afresh(cloud));
    PairList pairs;
    radius_pairs(cloud.p_G, r, &pairs);
    backend->sum(cloud, pairs, params);  // the device's covariances in point order
    EXPECT_EQ(backend->grid_sum(cloud, params).pair_sum, afresh(cloud));
    cloud.p_G[17] += Eigen::Vector3d(skin, 0, 0);  // a new grid, the same tag
    const KernelSums rebuilt = backend->grid_sum(cloud, params);
    EXPECT_TRUE(rebuilt.searched);
    EXPECT_EQ(rebuilt.pair_sum, afresh(cloud));
    cloud = built;
  }
}

// The device's sums are exact, so their bits do not depend on the order of the terms: the points
// shuffled, a grid kept with a skin against one built afresh, a pair list in reverse.
TEST(OpenCl, SumsAreTheSameBitsInAnyOrder) {
  const auto same_bits = [](const KernelSums& a, const KernelSums& b) {
    EXPECT_EQ(a.pairs, b.pairs);
    EXPECT_EQ(a.pair_sum, b.pair_sum);
    EXPECT_EQ(a.weight_sum, b.weight_sum);
    EXPECT_EQ(a.self_sum, b.self_sum);
  };
  for (const bool with_covariance : {false, true}) {
    WorldCloud cloud = random_cloud(3000, with_covariance, 31);
    for (auto& p : cloud.p_G) p = 2.0 * p;
    WorldCloud shuffled = cloud;
    std::vector<std::size_t> order(cloud.size());
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), std::mt19937(8));
    for (std::size_t k = 0; k < order.size(); ++k) {
      shuffled.p_G[k] = cloud.p_G[order[k]];
      shuffled.cov[k] = cloud.cov[order[k]];
      shuffled.scan[k] = cloud.scan[order[k]];
    }
    // The paper's sum, the tapered mean over pairs, the per-point mean.
    for (KernelParams params : {KernelParams{0.12, 0.03}, KernelParams{0.12, 0.03, 2, true},
                                KernelParams{0.12, 0.03, 2, true, true}}) {
      SCOPED_TRACE(testing::Message() << "covariance " << with_covariance << " gap "
                                      << params.min_scan_gap << " per point " << params.per_point);
      const KernelSums plain = make_opencl_backend()->grid_sum(cloud, params);
      ASSERT_GT(plain.pairs, 1000u);
      same_bits(plain, make_opencl_backend()->grid_sum(shuffled, params));
      OpenClOptions half_cells;  // cells of r / 2, partners within two cells
      half_cells.grid_cell_reach = 2;
      same_bits(plain, make_opencl_backend(half_cells)->grid_sum(shuffled, params));

      WorldCloud moved = cloud;  // built at `cloud`, evaluated within skin / 2 of it
      for (std::size_t i = 0; i < moved.size(); ++i) {
        moved.p_G[i] += Eigen::Vector3d(0.004, -0.003 * (i % 3), 0.002 * (i % 5 == 0));
      }
      KernelParams skinned = params;
      skinned.skin = 0.02;
      for (const int reach : {1, 2}) {
        OpenClOptions o;
        o.grid_cell_reach = reach;
        auto kept = make_opencl_backend(o);
        kept->grid_sum(cloud, skinned);
        const KernelSums reused = kept->grid_sum(moved, skinned);
        EXPECT_FALSE(reused.searched);
        same_bits(reused, make_opencl_backend()->grid_sum(moved, params));
      }

      PairList pairs, reversed;
      radius_pairs(cloud.p_G, params.radius, &pairs);
      reversed.first.assign(pairs.first.rbegin(), pairs.first.rend());
      reversed.second.assign(pairs.second.rbegin(), pairs.second.rend());
      same_bits(make_opencl_backend()->sum(cloud, pairs, params),
                make_opencl_backend()->sum(cloud, reversed, params));
    }
  }
}

// Clouds of 100,000 points or more are sorted into cells by a radix sort of the cells' indices,
// then by x within each cell; rows of more than 64 points are binary-searched in x, so a wrong
// order would lose pairs. The FLANN pair list, which sorts nothing, is the oracle: the same pairs
// and the same bits, for the paper's sum and the per-point mean.
TEST(OpenCl, LargeCloudsSortedInCellsKeepEveryPair) {
  WorldCloud cloud = random_cloud(120000, false, 5);
  for (auto& p : cloud.p_G) p.z() *= 0.1;  // a slab 2 cm thick: rows of ~100 points
  PairList pairs;
  radius_pairs(cloud.p_G, 0.02, &pairs);
  for (KernelParams params : {KernelParams{0.02, 0.01}, KernelParams{0.02, 0.01, 2, true, true}}) {
    SCOPED_TRACE(testing::Message() << "per point " << params.per_point);
    const KernelSums grid = make_opencl_backend()->grid_sum(cloud, params);
    const KernelSums list = make_opencl_backend()->sum(cloud, pairs, params);
    ASSERT_GT(list.pairs, 3000000u);
    EXPECT_EQ(grid.pairs, list.pairs);
    EXPECT_EQ(grid.pair_sum, list.pair_sum);
    EXPECT_EQ(grid.weight_sum, list.weight_sum);
    EXPECT_EQ(grid.self_sum, list.self_sum);
  }
}

// The device grid's default skin is kept on a sparse cloud and dropped on a dense one, after the
// first evaluation; either way the costs are those of no skin, to the bit.
TEST(OpenCl, DefaultSkinOnlyOnSparseClouds) {
  const Scene scene = corridor_scene(40, 200);
  for (const double radius : {0.03, 0.3}) {
    CostOptions options;
    options.sigma = radius / 3;
    options.radius = radius;
    CostFunction with_default(scene.log, scene.trajectory, options, make_opencl_backend());
    CostFunction without(scene.log, scene.trajectory, options, make_opencl_backend());
    Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.0, 0.0};
    with_default.set_default_skin(c);
    without.set_skin(0);
    const CostEvaluation first = with_default.evaluate(c);
    const bool sparse = first.pairs < CostFunction::kSparsePairsPerPoint * first.points;
    EXPECT_EQ(sparse, radius < 0.1) << first.pairs << " pairs, " << first.points << " points";
    EXPECT_EQ(first.cost, without.evaluate(c).cost);
    for (int step = 0; step < 3; ++step) {
      c.x += 1e-4;  // far less than half the skin
      EXPECT_EQ(with_default.evaluate(c).cost, without.evaluate(c).cost);
    }
    EXPECT_EQ(with_default.neighbour_searches(), sparse ? 1u : 4u) << "radius " << radius;
  }
}

// On a crowded cloud the grid switches to cells of r / 2 after its first build; the sums stay
// those of cells of r, to the bit, and match the reference.
TEST(OpenCl, CrowdedCloudsKeepTheirBitsWithHalfCells) {
  WorldCloud cloud;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1), n(-0.01, 0.01);
  for (int i = 0; i < 20000; ++i) {  // a 1 m x 1 m wall: ~290 points per cell of r = 0.12 m
    cloud.p_G.emplace_back(u(rng), 0.3 * u(rng) + n(rng), u(rng));
    cloud.cov.push_back({0, 0, 0, 0, 0, 0});
    cloud.scan.push_back(static_cast<std::uint32_t>(i / 100));
  }
  const KernelParams params{0.12, 0.03, 2, true, true};
  OpenClOptions whole_cells;
  whole_cells.grid_cell_reach = 1;
  const KernelSums expected = make_opencl_backend(whole_cells)->grid_sum(cloud, params);
  auto automatic = make_opencl_backend();
  for (int evaluation = 0; evaluation < 3; ++evaluation) {
    const KernelSums s = automatic->grid_sum(cloud, params);
    EXPECT_TRUE(s.searched);
    EXPECT_EQ(s.pairs, expected.pairs);
    EXPECT_EQ(s.pair_sum, expected.pair_sum);
    EXPECT_EQ(s.weight_sum, expected.weight_sum);
  }
  PairList pairs;
  radius_pairs(cloud.p_G, params.radius, &pairs);
  const KernelSums reference = make_cpu_backend()->sum(cloud, pairs, params);
  EXPECT_EQ(expected.pairs, reference.pairs);
  EXPECT_NEAR(expected.pair_sum, reference.pair_sum, 1e-9 * std::abs(reference.pair_sum));
}

TEST(OpenCl, DeviceIsFoundAndKernelsBuild) {
  const auto devices = list_opencl_devices();
  ASSERT_FALSE(devices.empty()) << "no OpenCL device: install pocl-opencl-icd";
  auto backend = make_opencl_backend();  // builds every kernel of rqe_sum.cl
  EXPECT_FALSE(backend->device().empty());
  OpenClOptions bad;
  bad.device = "no-such-device-xyz";
  EXPECT_THROW(make_opencl_backend(bad), Error);
  bad.device = "";
  bad.work_group_size = 100;
  EXPECT_THROW(make_opencl_backend(bad), Error);
  bad.work_group_size = 128;
  bad.grid_cell_reach = 3;
  EXPECT_THROW(make_opencl_backend(bad), Error);
}

TEST(Radius, DerivedFromTheLargestKernelStdDeviation) {
  const Scene scene = corridor_scene(10, 50);
  CostOptions options;
  options.sigma = 0.04;
  CostFunction no_cov(scene.log, scene.trajectory, options, make_cpu_backend());
  EXPECT_NEAR(no_cov.resolve_radius(Calibration{}), 3 * std::sqrt(2 * 0.04 * 0.04), 1e-15);
  // Without covariances the cloud-free rule (coarse stages, the pose correction) has the same bits.
  for (double sigma : {0.04, 0.011785, 0.0123}) {
    options.sigma = sigma;
    CostFunction cost(scene.log, scene.trajectory, options, make_cpu_backend());
    EXPECT_EQ(cost.resolve_radius(Calibration{}),
              radius_without_pose_noise(0, sigma, options.radius_stddevs))
        << sigma;
  }
  options.sigma = 0.04;
  options.pose_sigma_pos = 0.02;
  options.pose_sigma_rot = 0;
  CostFunction with_cov(scene.log, scene.trajectory, options, make_cpu_backend());
  Calibration c;
  c.scale = 2;  // Sigma = s^2 a^2 I
  EXPECT_NEAR(with_cov.resolve_radius(c), 3 * std::sqrt(2 * 0.04 * 0.04 + 2 * 4 * 0.02 * 0.02),
              1e-12);
  options.radius = 0.3;
  CostFunction fixed(scene.log, scene.trajectory, options, make_cpu_backend());
  EXPECT_EQ(fixed.resolve_radius(c), 0.3);
}

TEST(Cost, MeanIsTheAverageGaussianOverDistantScanPairs) {
  const Scene scene = corridor_scene(60, 200);
  CostOptions options;
  options.radius = 0.15;
  options.kind = CostKind::kMean;
  options.min_scan_gap = 10;
  CostFunction cpu(scene.log, scene.trajectory, options, make_cpu_backend());
  CostFunction gpu(scene.log, scene.trajectory, options, make_opencl_backend());
  const Calibration c{0.1, 0.05, -0.1, 0.02, 0.03, -0.1, 1.0, 0.0};
  const CostEvaluation a = cpu.evaluate(c), b = gpu.evaluate(c);
  const Brute want = brute_force(cpu.cloud(), 0.15, options.sigma, 10);
  EXPECT_EQ(a.pairs, want.pairs);
  EXPECT_NEAR(a.cost, -want.pair_sum / static_cast<double>(want.pairs), 1e-12 * std::abs(a.cost));
  EXPECT_NEAR(b.cost, a.cost, 1e-10 * std::abs(a.cost));
  EXPECT_NEAR(a.entropy, -std::log(-a.cost), 1e-12);
  EXPECT_EQ(cost_kind_from_name("mean"), CostKind::kMean);
  EXPECT_THROW(cost_kind_from_name("median"), Error);
}

TEST(Cost, NoOverlapIsAnError) {
  Scene scene = corridor_scene(10, 50);
  CostOptions options;
  CostFunction cost(scene.log, scene.trajectory, options, make_cpu_backend());
  Calibration c;
  c.time_offset = 1000;
  try {
    cost.evaluate(c);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("no scan lies within the pose time span"),
              std::string::npos);
  }
}

// calibrate's --plane-normal-radius auto: twice the kernel's radius (derived or set) for poses
// whose white rotation noise is under the threshold, unsmoothed poses (0) included; else the
// kernel's own (0).
TEST(Cost, PlaneNormalRadiusFollowsThePoseNoise) {
  CostOptions options;
  const double r = radius_without_pose_noise(0, options.sigma, options.radius_stddevs);
  EXPECT_EQ(plane_normal_radius_for(options, 0), 2 * r);
  EXPECT_EQ(plane_normal_radius_for(options, deg2rad(0.5)), 2 * r);
  EXPECT_EQ(plane_normal_radius_for(options, kWideNormalsBelowRotationNoise), 0);
  EXPECT_EQ(plane_normal_radius_for(options, deg2rad(0.73)), 0);  // 3/4 of the paper's noise
  EXPECT_EQ(plane_normal_radius_for(options, deg2rad(1)), 0);
  options.radius = 0.3;
  EXPECT_EQ(plane_normal_radius_for(options, 0), 0.6);
}

// Each option out of its range is refused with its own name, and the defaults pass.
TEST(Cost, OptionsOutOfRangeAreRefusedByName) {
  std::string why;
  EXPECT_TRUE(CostOptions().IsValid(&why)) << why;
  const struct {
    const char* name;
    double CostOptions::*field;
    double bad;
  } cases[] = {{"sigma", &CostOptions::sigma, 0},
               {"radius", &CostOptions::radius, -1},
               {"radius_stddevs", &CostOptions::radius_stddevs, NAN},
               {"pose_sigma_pos", &CostOptions::pose_sigma_pos, -1e-3},
               {"pose_sigma_rot", &CostOptions::pose_sigma_rot, INFINITY},
               {"range_sigma", &CostOptions::range_sigma, -1},
               {"partner_floor", &CostOptions::partner_floor, NAN},
               {"plane_smear", &CostOptions::plane_smear, -0.1},
               {"plane_normal_radius", &CostOptions::plane_normal_radius, -0.1},
               {"plane_flatness_radius", &CostOptions::plane_flatness_radius, INFINITY},
               {"plane_flatness", &CostOptions::plane_flatness, 0},
               {"plane_softness", &CostOptions::plane_softness, 0.5},
               {"plane_max_tilt", &CostOptions::plane_max_tilt, 2}};
  for (const auto& c : cases) {
    CostOptions o;
    o.*c.field = c.bad;
    why.clear();
    EXPECT_FALSE(o.IsValid(&why)) << c.name;
    EXPECT_EQ(why.rfind(std::string(c.name) + " ", 0), 0u) << c.name << ": " << why;
  }
}
// The plane smear (CostOptions::plane_smear) lies in each point's surface: on the simulated room's
// end walls (x = +-5 m), noise-free, its covariance is s^2 along y and z and none along x.
TEST(Cost, PlaneSmearLiesInTheSurface) {
  SimOptions sim;
  sim.env = "room";
  sim.duration = 2;
  sim.beam_step = deg2rad(1);
  sim.range_noise = 0;
  sim.pose_noise_pos = 0;
  sim.pose_noise_rot = 0;
  const SimLog log = simulate(sim);
  CostOptions options;
  options.kind = CostKind::kPointMean;
  options.taper = true;
  options.radius = 0.3;
  options.plane_smear = 0.2;
  const double s2 = options.plane_smear * options.plane_smear;
  const LidarLog scans = log.lidar_log();
  const Trajectory poses = log.trajectory();
  CostFunction cost(scans, poses, options, make_cpu_backend());
  cost.evaluate(log.truth);
  const WorldCloud& cloud = cost.cloud();
  std::size_t wall = 0, smeared = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Eigen::Vector3d& p = cloud.p_G[i];
    // More than the radius from the other walls, the floor, the ceiling and the furniture.
    if (std::abs(p.x()) < 5 - 1e-3 || p.y() < -3.7 || p.y() > 0.2 || p.z() < 0.3 || p.z() > 2.7) {
      continue;
    }
    ++wall;
    const SymMat3& c = cloud.cov[i];
    if (c[0] + c[3] + c[5] == 0) continue;  // no plane found
    ++smeared;
    EXPECT_NEAR(c[3] + c[5], 2 * s2, 1e-3 * s2);  // the trace lies in y and z
    EXPECT_LT(c[0], s2 * std::pow(std::sin(deg2rad(1)), 2)) << "normal more than 1 deg off x";
  }
  EXPECT_GT(wall, 500u);
  EXPECT_GT(smeared, 0.9 * static_cast<double>(wall));
}
