// Rotations, Euler angles, quaternions and pose interpolation against hand-computed answers.
#include <gtest/gtest.h>

#include <random>

#include "rqecal/calibration.hpp"
#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/trajectory.hpp"

using namespace rqecal;

namespace {

Eigen::Matrix3d Rx(double a) {
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a);
  return R;
}
Eigen::Matrix3d Ry(double a) {
  Eigen::Matrix3d R;
  R << std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a);
  return R;
}
Eigen::Matrix3d Rz(double a) {
  Eigen::Matrix3d R;
  R << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return R;
}

}  // namespace

TEST(Geometry, RpyIsZyxProductOfElementaryRotations) {
  const double roll = 0.3, pitch = -0.7, yaw = 2.1;
  EXPECT_TRUE(rotation_from_rpy(roll, pitch, yaw).isApprox(Rz(yaw) * Ry(pitch) * Rx(roll), 1e-14));
}

TEST(Geometry, YawOfNinetyDegreesTurnsXIntoY) {
  const Eigen::Vector3d v = rotation_from_rpy(0, 0, deg2rad(90)) * Eigen::Vector3d::UnitX();
  EXPECT_NEAR(v.x(), 0, 1e-15);
  EXPECT_NEAR(v.y(), 1, 1e-15);
  EXPECT_NEAR(v.z(), 0, 1e-15);
}

TEST(Geometry, RpyRoundTripsOverRandomAngles) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> angle(-3.1, 3.1), half(-1.5, 1.5);
  for (int n = 0; n < 1000; ++n) {
    const Eigen::Vector3d rpy(angle(rng), half(rng), angle(rng));
    const Eigen::Vector3d back = rpy_from_rotation(rotation_from_rpy(rpy[0], rpy[1], rpy[2]));
    EXPECT_NEAR((back - rpy).norm(), 0, 1e-12) << rpy.transpose();
  }
}

TEST(Geometry, GimbalLockStillGivesTheSameRotation) {
  const Eigen::Matrix3d R = rotation_from_rpy(0.4, kPi / 2, -0.2);
  const Eigen::Vector3d rpy = rpy_from_rotation(R);
  EXPECT_TRUE(rotation_from_rpy(rpy[0], rpy[1], rpy[2]).isApprox(R, 1e-9));
}

TEST(Geometry, QuaternionOfCalibrationMatchesItsMatrix) {
  Calibration c;
  c.roll = deg2rad(10);
  c.pitch = deg2rad(-20);
  c.yaw = deg2rad(30);
  const Eigen::Quaterniond q(c.R_C_L());
  // Hand product of the elementary quaternions qz * qy * qx.
  const Eigen::Quaterniond qx(std::cos(c.roll / 2), std::sin(c.roll / 2), 0, 0);
  const Eigen::Quaterniond qy(std::cos(c.pitch / 2), 0, std::sin(c.pitch / 2), 0);
  const Eigen::Quaterniond qz(std::cos(c.yaw / 2), 0, 0, std::sin(c.yaw / 2));
  EXPECT_NEAR(q.angularDistance(qz * qy * qx), 0, 1e-12);
  EXPECT_TRUE(c.T_C_L().linear().isApprox(c.R_C_L()));
}

TEST(Geometry, ExpSo3MatchesAngleAxisAndSkewIsCrossProduct) {
  const Eigen::Vector3d w(0.1, -0.4, 0.25), a(1, 2, 3), b(-0.5, 0.7, 2);
  EXPECT_TRUE(exp_so3(w).isApprox(Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix()));
  EXPECT_TRUE((skew(a) * b).isApprox(a.cross(b)));
  EXPECT_TRUE(exp_so3(Eigen::Vector3d::Zero()).isIdentity());
}

TEST(Geometry, ParamNamesRoundTrip) {
  for (int p = 0; p < kNumParams; ++p) EXPECT_EQ(param_index(param_name(p)), p);
  EXPECT_EQ(param_index("bogus"), -1);
  const Calibration c{1, 2, 3, 4, 5, 6, 7, 8};
  EXPECT_EQ(Calibration::from_array(c.to_array()).to_array(), c.to_array());
}

TEST(Geometry, LogSo3InvertsExpSo3) {
  for (const Eigen::Vector3d& w :
       {Eigen::Vector3d(0.3, -0.2, 0.1), Eigen::Vector3d(0, 0, 3.0), Eigen::Vector3d(1e-9, 0, 0)}) {
    EXPECT_LT((log_so3(exp_so3(w)) - w).norm(), 1e-12) << w.transpose();
  }
  EXPECT_EQ(log_so3(Eigen::Matrix3d::Identity()), Eigen::Vector3d::Zero());
}

TEST(Interpolation, MidpointIsHalfwayInTranslationAndSlerpInRotation) {
  Pose a, b;
  a.stamp = 10;
  b.stamp = 12;
  a.t_G_C = {0, 0, 0};
  b.t_G_C = {2, 4, -6};
  b.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(deg2rad(90), Eigen::Vector3d::UnitZ()));
  const Trajectory trajectory({a, b});
  Eigen::Quaterniond q;
  Eigen::Vector3d t;
  ASSERT_TRUE(trajectory.interpolate(11, &q, &t));
  EXPECT_TRUE(t.isApprox(Eigen::Vector3d(1, 2, -3)));
  EXPECT_NEAR(rad2deg(rpy_from_rotation(q.toRotationMatrix())[2]), 45, 1e-12);
  ASSERT_TRUE(trajectory.interpolate(11.5, &q, &t));
  EXPECT_NEAR(rad2deg(rpy_from_rotation(q.toRotationMatrix())[2]), 67.5, 1e-12);
  EXPECT_TRUE(t.isApprox(Eigen::Vector3d(1.5, 3, -4.5)));
}

TEST(Trajectory, LargestTurnIsTheWidestRotationFromTheFirstPose) {
  Pose a, b, c, d;
  a.stamp = 0;
  b.stamp = 1;
  c.stamp = 2;
  d.stamp = 3;
  a.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(deg2rad(10), Eigen::Vector3d::UnitX()));
  b.q_G_C = a.q_G_C * Eigen::Quaterniond(Eigen::AngleAxisd(deg2rad(30), Eigen::Vector3d::UnitZ()));
  c.q_G_C = a.q_G_C * Eigen::Quaterniond(Eigen::AngleAxisd(deg2rad(-12), Eigen::Vector3d::UnitY()));
  d.q_G_C = Eigen::Quaterniond(-a.q_G_C.coeffs());  // the same rotation, the other sign
  EXPECT_NEAR(rad2deg(largest_turn(Trajectory({a, b, c, d}))), 30, 1e-9);
  b.q_G_C = c.q_G_C = a.q_G_C;
  b.t_G_C = {5, 0, 0};  // moving without turning
  EXPECT_EQ(largest_turn(Trajectory({a, b, c, d})), 0);
  EXPECT_EQ(largest_turn(Trajectory()), 0);
}

TEST(Interpolation, EndpointsIncludedOutsideRejected) {
  Pose a, b, c;
  a.stamp = 0;
  b.stamp = 1;
  c.stamp = 3;
  c.t_G_C = {3, 0, 0};
  b.t_G_C = {1, 0, 0};
  const Trajectory trajectory({a, b, c});
  Eigen::Quaterniond q;
  Eigen::Vector3d t;
  EXPECT_TRUE(trajectory.interpolate(0, &q, &t));
  EXPECT_TRUE(t.isZero());
  EXPECT_TRUE(trajectory.interpolate(3, &q, &t));
  EXPECT_TRUE(t.isApprox(Eigen::Vector3d(3, 0, 0)));
  EXPECT_TRUE(trajectory.interpolate(2, &q, &t));  // second bracket
  EXPECT_TRUE(t.isApprox(Eigen::Vector3d(2, 0, 0)));
  EXPECT_FALSE(trajectory.interpolate(-1e-9, &q, &t));
  EXPECT_FALSE(trajectory.interpolate(3 + 1e-9, &q, &t));
  EXPECT_FALSE(trajectory.interpolate(std::nan(""), &q, &t));
}

TEST(Interpolation, SlerpTakesTheShorterArc) {
  Pose a, b;
  b.stamp = 1;
  a.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(deg2rad(170), Eigen::Vector3d::UnitZ()));
  // -q is the same rotation as q; the interpolation must not care about the sign.
  const Eigen::Quaterniond r(Eigen::AngleAxisd(deg2rad(-170), Eigen::Vector3d::UnitZ()));
  b.q_G_C = Eigen::Quaterniond(-r.w(), -r.x(), -r.y(), -r.z());
  const Trajectory trajectory({a, b});
  Eigen::Quaterniond q;
  Eigen::Vector3d t;
  ASSERT_TRUE(trajectory.interpolate(0.5, &q, &t));
  EXPECT_NEAR(std::abs(rad2deg(rpy_from_rotation(q.toRotationMatrix())[2])), 180, 1e-9);
}

TEST(Smoothing, KeepsQuadraticMotionAndConstantRateRotation) {
  std::vector<Pose> poses;
  const Eigen::Vector3d axis = Eigen::Vector3d(1, -2, 0.5).normalized();
  for (int k = 0; k < 400; ++k) {
    Pose p;
    p.stamp = 0.005 * k;
    const double t = p.stamp;
    p.t_G_C = {1 + 2 * t - 0.5 * t * t, -t + 3 * t * t, 0.2 * t};
    p.q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(0.7 * t, axis));
    poses.push_back(p);
  }
  const Trajectory smooth = smooth_trajectory(Trajectory(poses), 0.05);
  for (std::size_t k = 0; k < poses.size(); ++k) {
    EXPECT_LT((smooth.poses()[k].t_G_C - poses[k].t_G_C).norm(), 1e-9) << k;
    EXPECT_LT(smooth.poses()[k].q_G_C.angularDistance(poses[k].q_G_C), 1e-9) << k;
  }
}

// A quadratic local fit shrinks a sinusoid's amplitude by about (omega sigma)^4 / 8 (1.9 % at
// 0.5 Hz, sigma 0.2 s), which biases the scale; the quartic fit must keep it within 0.3 %.
TEST(Smoothing, KeepsTheAmplitudeOfFastSinusoids) {
  std::vector<Pose> poses;
  const double omega = 2 * kPi * 0.5;
  for (int k = 0; k < 2000; ++k) {
    Pose p;
    p.stamp = 0.005 * k;
    p.t_G_C = {std::sin(omega * p.stamp), 0, 0};
    poses.push_back(p);
  }
  const Trajectory smooth = smooth_trajectory(Trajectory(poses), 0.2);
  for (std::size_t k = 200; k + 200 < poses.size(); ++k) {  // away from the ends
    EXPECT_NEAR(smooth.poses()[k].t_G_C.x(), poses[k].t_G_C.x(), 3e-3) << k;
  }
}

TEST(Smoothing, ReducesWhiteNoise) {
  std::mt19937 rng(1);
  std::normal_distribution<double> noise(0, 0.05);
  std::vector<Pose> truth, noisy;
  for (int k = 0; k < 2000; ++k) {
    Pose p;
    p.stamp = 0.005 * k;
    p.t_G_C = {std::sin(p.stamp), std::cos(0.5 * p.stamp), 0.1 * p.stamp};
    p.q_G_C = Eigen::Quaterniond(rotation_from_rpy(0.2 * std::sin(p.stamp), 0.1, 0.3 * p.stamp));
    truth.push_back(p);
    p.t_G_C += Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    p.q_G_C =
        Eigen::Quaterniond(exp_so3(0.35 * Eigen::Vector3d(noise(rng), noise(rng), noise(rng))) *
                           p.q_G_C.toRotationMatrix());
    noisy.push_back(p);
  }
  const Trajectory smooth = smooth_trajectory(Trajectory(noisy), 0.2);
  double raw_t = 0, smooth_t = 0, raw_r = 0, smooth_r = 0;
  for (std::size_t k = 200; k < 1800; ++k) {  // away from the ends
    raw_t += (noisy[k].t_G_C - truth[k].t_G_C).squaredNorm();
    smooth_t += (smooth.poses()[k].t_G_C - truth[k].t_G_C).squaredNorm();
    raw_r += std::pow(noisy[k].q_G_C.angularDistance(truth[k].q_G_C), 2);
    smooth_r += std::pow(smooth.poses()[k].q_G_C.angularDistance(truth[k].q_G_C), 2);
  }
  // About 10x lower RMS error: the window holds ~200 poses, a quadratic fit keeps ~1/10th.
  EXPECT_LT(std::sqrt(smooth_t / raw_t), 0.2);
  EXPECT_LT(std::sqrt(smooth_r / raw_r), 0.2);
  EXPECT_THROW(smooth_trajectory(Trajectory(noisy), 0), rqecal::Error);
}
