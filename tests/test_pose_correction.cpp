// Pose correction with the lidar: the correction's geometry, the noise estimate, the objective's
// gradient against central differences, and that the estimate follows the true slow noise.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <utility>
#include <vector>

#include "rqecal/geometry.hpp"
#include "rqecal/pose_correction.hpp"
#include "rqecal/simulate.hpp"

namespace rqecal {
namespace {

CostOptions point_mean() {
  CostOptions o;
  o.kind = CostKind::kPointMean;
  o.taper = true;
  return o;
}

TEST(PoseCorrection, RotatesEachPoseByTheNodesInterpolatedLinearly) {
  std::vector<Pose> poses(4);
  for (int k = 0; k < 4; ++k) {
    poses[k].stamp = 0.5 * k;
    poses[k].t_G_C = Eigen::Vector3d(k, 2, 3);
    poses[k].q_G_C = Eigen::Quaterniond(Eigen::AngleAxisd(0.1 * k, Eigen::Vector3d::UnitX()));
  }
  PoseCorrection c;
  c.t0 = 0;
  c.spacing = 1;
  c.theta = {{0, 0, 0.2}, {0, 0.4, 0}};
  const Trajectory out = c.apply(Trajectory(poses));
  for (int k = 0; k < 4; ++k) {
    const double a = std::min(1.0, 0.5 * k);  // held beyond the last node (t = 1.5)
    const Eigen::Vector3d theta(0, 0.4 * a, 0.2 * (1 - a));
    const Eigen::Matrix3d expected = exp_so3(theta) * poses[k].q_G_C.toRotationMatrix();
    EXPECT_LT((out.poses()[k].q_G_C.toRotationMatrix() - expected).norm(), 1e-12) << k;
    EXPECT_EQ(out.poses()[k].t_G_C, poses[k].t_G_C) << k;  // positions are kept
  }
  EXPECT_NEAR(c.rms_deg(), rad2deg(std::sqrt((0.04 + 0.16) / 6)), 1e-12);
}

TEST(PoseCorrection, WhiteRotationNoiseIsWhatSmoothingTookAway) {
  SimOptions o;
  o.env = "plane_city";
  o.duration = 5;
  o.beam_step = deg2rad(2);
  for (const double noise_deg : {1.0, 0.3}) {
    o.pose_noise_rot = deg2rad(noise_deg);
    const Trajectory raw = simulate(o).trajectory();
    // The 0.2 s quartic keeps ~1.8 % of the noise's power (docs/cost.md), the rest comes back.
    const double estimate = rad2deg(white_rotation_noise(raw, smooth_trajectory(raw, 0.2)));
    EXPECT_NEAR(estimate, noise_deg * std::sqrt(1 - 0.018), 0.03 * noise_deg) << noise_deg;
  }
  o.pose_noise_rot = 0;
  o.pose_noise_pos = 0;
  const Trajectory still = simulate(o).trajectory();
  EXPECT_LT(rad2deg(white_rotation_noise(still, smooth_trajectory(still, 0.2))), 0.01);
}

TEST(PoseCorrection, GradientMatchesCentralDifferences) {
  SimOptions o;
  o.env = "plane_city";
  o.duration = 4;
  o.beam_step = deg2rad(1);
  const SimLog sim = simulate(o);
  const LidarLog log = sim.lidar_log();
  const Trajectory poses = smooth_trajectory(sim.trajectory(), 0.2);
  const PoseCorrection nodes = PoseCorrection::zero_over(poses, 0.25);
  // Rotations alone, then with positions on three and on two axes (1 cm prior per node), then
  // with the calibration free too; without and with the partner floor; the plane kernel (its
  // normals found at the first evaluation, with a ramp of flatness so that some blend).
  struct Case {
    double position_std;
    int axes;
    bool joint;
    double floor;
    bool planes = false;
  };
  for (const auto& [position_std, axes, joint, floor, planes] :
       {Case{0.0, 3, false, 0.0}, Case{0.01, 3, false, 0.0}, Case{0.01, 2, false, 0.0},
        Case{0.01, 3, true, 0.0}, Case{0.0, 3, false, 1.0}, Case{0.01, 3, true, 1.0},
        Case{0.01, 3, true, 1.0, true}}) {
    CostOptions cost = point_mean();
    cost.partner_floor = floor;
    cost.plane_kernel = planes;
    cost.plane_softness = 2;
    PoseCorrectionObjective objective(log, poses, sim.truth, cost, nodes, deg2rad(0.2), 0.03,
                                      position_std, axes, joint);
    std::mt19937 rng(7);
    std::normal_distribution<double> normal(0, 0.5);
    std::vector<double> u(objective.size());
    for (double& v : u) v = normal(rng);
    std::vector<double> grad(u.size());
    objective(u.data(), grad.data());
    const double h = 1e-3;  // 0.0002 deg or 10 um: the pairs crossing the radius do not show
    const auto central = [&](std::size_t k, double step) {
      std::vector<double> up = u, down = u;
      up[k] += step;
      down[k] -= step;
      return (objective(up.data(), nullptr) - objective(down.data(), nullptr)) / (2 * step);
    };
    // Every 7th coordinate, and the calibration's seven when they are free.
    std::vector<std::size_t> coordinates;
    for (std::size_t k = 0; k < u.size(); k += 7) coordinates.push_back(k);
    for (std::size_t k = u.size() - (joint ? 7 : 0); k < u.size(); ++k) coordinates.push_back(k);
    int jumps = 0;
    for (const std::size_t k : coordinates) {
      double numeric = central(k, h);
      // Without the floor the cost jumps where a point's last partner leaves the radius (its
      // mean drops out of the average); a stencil across such a jump disagrees with one a tenth
      // as wide. With the floor there is no jump to step over.
      const double narrow = central(k, h / 10);
      if (floor == 0 && std::abs(numeric - narrow) > 1e-3 * std::abs(narrow) + 1e-3) {
        ++jumps;
        numeric = narrow;
      }
      EXPECT_NEAR(grad[k], numeric, 1e-5 * std::abs(numeric) + 1e-5)
          << "coordinate " << k << " of " << u.size() << ", position std " << position_std << ", "
          << axes << " axes" << (joint ? ", calibration free" : "") << ", floor " << floor
          << (planes ? ", plane kernel" : "");
    }
    EXPECT_LE(jumps, 2) << "stencils across a jump";
  }
}

TEST(PoseCorrection, FollowsTheTrueSlowRotationNoise) {
  SimOptions o;
  o.env = "plane_city";
  o.seed = 2;
  o.duration = 10;
  o.beam_step = deg2rad(0.5);
  const SimLog sim = simulate(o);
  const Trajectory raw = sim.trajectory();
  const Trajectory poses = smooth_trajectory(raw, 0.2);
  o.pose_noise_pos = 0;
  o.pose_noise_rot = 0;
  const Trajectory truth = simulate(o).trajectory();  // the same motion, no noise
  const LidarLog log = sim.lidar_log().prepared(deg2rad(4), 2);
  PoseCorrectionOptions options;
  options.stride = 1;  // the log is thinned already
  const PoseCorrectionReport r = estimate_pose_correction(
      log, poses, sim.truth, point_mean(), white_rotation_noise(raw, poses), options);
  const std::vector<Eigen::Vector3d> noise = true_slow_residual(poses, truth, 0.25).theta;
  // Per axis: the noise's rms, and what is left after the correction.
  Eigen::Vector3d before = Eigen::Vector3d::Zero(), after = Eigen::Vector3d::Zero();
  for (std::size_t n = 1; n + 1 < noise.size(); ++n) {  // the end nodes see half a span
    before += noise[n].cwiseAbs2();
    after += (noise[n] - r.correction.theta[n]).cwiseAbs2();
  }
  // Measured: roll 0.110 -> 0.091, pitch 0.105 -> 0.102, yaw 0.112 -> 0.058 deg. A horizontal
  // lidar among walls sees yaw best and pitch hardly at all (docs/cost.md).
  EXPECT_LT(after[2], 0.6 * 0.6 * before[2]);        // yaw: less than 0.6 of its rms is left
  EXPECT_LT(after[0], before[0]);                    // roll
  EXPECT_LT(after.sum(), 0.9 * 0.9 * before.sum());  // all three: less than 0.9
  EXPECT_LT(r.final_objective, r.initial_objective);
}

}  // namespace
}  // namespace rqecal
