// The point Jacobian against numeric differentiation, and the propagated covariance.
#include <gtest/gtest.h>

#include <random>

#include "rqecal/cloud.hpp"

using namespace rqecal;

namespace {

// p_G under a pose perturbation (dt, dtheta): s (t + dt) + Exp(dtheta) R q.
Eigen::Vector3d perturbed(const Eigen::Matrix<double, 6, 1>& delta, const Eigen::Matrix3d& R,
                          const Eigen::Vector3d& t, const Eigen::Vector3d& q, double s) {
  return s * (t + delta.head<3>()) + exp_so3(delta.tail<3>()) * R * q;
}

}  // namespace

TEST(Jacobian, MatchesCentralDifferences) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0, 1);
  for (int trial = 0; trial < 50; ++trial) {
    const Eigen::Matrix3d R = rotation_from_rpy(n(rng), 0.5 * n(rng), n(rng));
    const Eigen::Vector3d t(n(rng), n(rng), n(rng)), q(5 * n(rng), 5 * n(rng), n(rng));
    const double s = 0.5 + std::abs(n(rng));
    const auto J = point_jacobian(R, q, s);
    const double h = 1e-6;
    for (int k = 0; k < 6; ++k) {
      Eigen::Matrix<double, 6, 1> d = Eigen::Matrix<double, 6, 1>::Zero();
      d[k] = h;
      const Eigen::Vector3d column =
          (perturbed(d, R, t, q, s) - perturbed(-d, R, t, q, s)) / (2 * h);
      EXPECT_LT((column - J.col(k)).norm(), 1e-7 * (1 + q.norm())) << "column " << k;
    }
  }
}

TEST(Jacobian, ProjectedCovarianceIsJQJt) {
  LidarLog log;
  log.add(0.5, {{3, 1, 0}, {-2, 4, 0}});
  Pose a, b;
  a.stamp = 0;
  b.stamp = 1;
  b.t_G_C = {1, 2, 3};
  b.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d(1, 2, 3).normalized()));
  const Trajectory trajectory({a, b});
  const Calibration calib{0.1, -0.2, 0.3, 0.05, -0.1, 0.2, 1.7, 0};
  Matrix6d Q = pose_covariance(0.03, 0.01);
  Q(0, 4) = Q(4, 0) = 1e-5;  // a correlated term, as a PoseWithCovariance may carry
  WorldCloud cloud;
  project(log, trajectory, calib, Q, &cloud);
  ASSERT_EQ(cloud.size(), 2u);
  Eigen::Quaterniond q_k;
  Eigen::Vector3d t_k;
  ASSERT_TRUE(trajectory.interpolate(0.5, &q_k, &t_k));
  for (int i = 0; i < 2; ++i) {
    const Eigen::Vector3d q = calib.R_C_L() * log.points_L[i] + calib.t_C_L();
    const Eigen::Vector3d p = calib.scale * t_k + q_k * q;
    EXPECT_LT((cloud.p_G[i] - p).norm(), 1e-12);
    const auto J = point_jacobian(q_k.toRotationMatrix(), q, calib.scale);
    const Eigen::Matrix3d S = J * Q * J.transpose();
    const SymMat3& c = cloud.cov[i];
    EXPECT_NEAR(c[0], S(0, 0), 1e-15);
    EXPECT_NEAR(c[1], S(0, 1), 1e-15);
    EXPECT_NEAR(c[2], S(0, 2), 1e-15);
    EXPECT_NEAR(c[3], S(1, 1), 1e-15);
    EXPECT_NEAR(c[4], S(1, 2), 1e-15);
    EXPECT_NEAR(c[5], S(2, 2), 1e-15);
    // Closed form for diagonal Q: s^2 a^2 I + b^2 (|u|^2 I - u u^T), u = R_k q.
    const Eigen::Vector3d u = q_k * q;
    const Eigen::Matrix3d closed =
        calib.scale * calib.scale * 0.03 * 0.03 * Eigen::Matrix3d::Identity() +
        1e-4 * (u.squaredNorm() * Eigen::Matrix3d::Identity() - u * u.transpose());
    const auto J0 = point_jacobian(q_k.toRotationMatrix(), q, calib.scale);
    const Matrix6d Q0 = pose_covariance(0.03, 0.01);
    EXPECT_TRUE((J0 * Q0 * J0.transpose()).isApprox(closed, 1e-12));
  }
}

TEST(Projection, DropsAndCountsScansOutsideThePoses) {
  LidarLog log;
  log.add(-0.1, {{1, 0, 0}});
  log.add(0.2, {{1, 0, 0}, {2, 0, 0}});
  log.add(0.95, {{1, 0, 0}});
  Pose a, b;
  b.stamp = 1;
  const Trajectory trajectory({a, b});
  WorldCloud cloud;
  Calibration calib;
  calib.time_offset = 0.1;  // 0.95 + 0.1 is past the last pose; -0.1 + 0.1 is the first
  project(log, trajectory, calib, Matrix6d::Zero(), &cloud);
  EXPECT_EQ(cloud.scans_used, 2u);
  EXPECT_EQ(cloud.scans_dropped, 1u);
  EXPECT_EQ(cloud.size(), 3u);
  EXPECT_EQ(cloud.scan, (std::vector<std::uint32_t>{0, 1, 1}));
}

// A cloud large enough to be projected on two threads: every point where the chain puts it, in
// scan order, with the scans outside the poses dropped at both ends.
TEST(Projection, LargeCloudsMatchThePointByPointChain) {
  LidarLog log;
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(-5, 5);
  for (int k = 0; k < 300; ++k) {
    std::vector<Eigen::Vector3d> points;
    for (int i = 0; i < 250 + k % 7; ++i) points.emplace_back(u(rng), u(rng), 0);
    log.add(-0.05 + 0.01 * k, points);  // scans before 0 and after 2.5 s have no pose
  }
  Pose a, b;
  b.stamp = 2.5;
  b.t_G_C = {3, -1, 0.5};
  b.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, -2, 3).normalized()));
  const Trajectory trajectory({a, b});
  const Calibration calib{0.1, -0.2, 0.3, 0.05, -0.1, 0.2, 1.3, 0};
  WorldCloud cloud;
  project(log, trajectory, calib, pose_covariance(0.01, 0.002), &cloud);
  WorldCloud expected;
  for (std::size_t k = 0; k < log.num_scans(); ++k) {
    Eigen::Quaterniond q_k;
    Eigen::Vector3d t_k;
    if (!trajectory.interpolate(log.stamps[k], &q_k, &t_k)) continue;
    for (std::size_t n = log.scan_begin[k]; n < log.scan_begin[k + 1]; ++n) {
      const Eigen::Vector3d q = calib.R_C_L() * log.points_L[n] + calib.t_C_L();
      expected.p_G.push_back(calib.scale * t_k + q_k.toRotationMatrix() * q);
      expected.scan.push_back(static_cast<std::uint32_t>(k));
    }
  }
  ASSERT_GT(expected.p_G.size(), 60000u);
  EXPECT_EQ(cloud.scans_dropped, 50u);
  EXPECT_EQ(cloud.scans_used, 250u);
  ASSERT_EQ(cloud.size(), expected.p_G.size());
  EXPECT_EQ(cloud.scan, expected.scan);
  double worst = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    worst = std::max(worst, (cloud.p_G[i] - expected.p_G[i]).norm());
  }
  EXPECT_LT(worst, 1e-12);
  EXPECT_FALSE(cloud.zero_covariance);
  EXPECT_GT(cloud.cov.back()[0], 0);
  project(log, trajectory, calib, Matrix6d::Zero(), &cloud);
  EXPECT_TRUE(cloud.zero_covariance);
}
