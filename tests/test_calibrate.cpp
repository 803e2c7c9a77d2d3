// End to end: a simulated room log with a known calibration, calibrated from a start 5 cm and 5
// degrees away on every axis, scale held at the truth.
#include <gtest/gtest.h>

#include "rqecal/calibrate.hpp"
#include "rqecal/error.hpp"
#include "rqecal/simulate.hpp"

using namespace rqecal;

namespace {

double translation_error(const Calibration& a, const Calibration& b) {
  return (a.t_C_L() - b.t_C_L()).norm();
}

double rotation_error_deg(const Calibration& a, const Calibration& b) {
  return rad2deg(Eigen::AngleAxisd(a.R_C_L().transpose() * b.R_C_L()).angle());
}

}  // namespace

TEST(Calibrate, RecoversARoomCalibrationWithTheScaleHeld) {
  SimOptions sim;
  sim.env = "room";
  sim.seed = 3;
  sim.duration = 8;
  sim.beam_step = deg2rad(0.5);
  const SimLog log = simulate(sim);
  const LidarLog scans = log.lidar_log();
  const Trajectory poses = log.trajectory();

  CostOptions cost_options;
  cost_options.sigma = 0.05;
  cost_options.radius = 0.15;
  CostFunction cost(scans, poses, cost_options, make_opencl_backend());
  cost.set_skin(0.075);

  CalibrateOptions options;
  options.initial = log.truth;
  options.initial.x += 0.05;
  options.initial.y -= 0.05;
  options.initial.z += 0.05;
  options.initial.roll += deg2rad(5);
  options.initial.pitch -= deg2rad(5);
  options.initial.yaw += deg2rad(5);
  const CalibrationReport report = calibrate(cost, options);
  const double truth_cost = cost.evaluate(log.truth).cost;

  EXPECT_LE(report.final_cost, truth_cost);
  EXPECT_LT(report.final_cost, report.initial_cost);
  EXPECT_EQ(report.result.scale, log.truth.scale);
  EXPECT_EQ(report.result.time_offset, 0.0);
  const double t0 = translation_error(options.initial, log.truth);
  const double r0 = rotation_error_deg(options.initial, log.truth);
  const double t1 = translation_error(report.result, log.truth);
  const double r1 = rotation_error_deg(report.result, log.truth);
  EXPECT_LT(t1, t0);
  EXPECT_LT(r1, r0);
  RecordProperty("translation_error_mm", std::to_string(1000 * t1));
  RecordProperty("rotation_error_deg", std::to_string(r1));
  std::printf("start %.1f mm %.2f deg -> end %.1f mm %.3f deg, %d evaluations, %s\n", 1000 * t0,
              r0, 1000 * t1, r1, report.evaluations, report.termination.c_str());
}

TEST(Calibrate, InvalidOptionsAreReported) {
  SimOptions sim;
  sim.duration = 1;
  sim.beam_step = deg2rad(2);
  const SimLog log = simulate(sim);
  const LidarLog scans = log.lidar_log();
  const Trajectory poses = log.trajectory();
  CostFunction cost(scans, poses, CostOptions{}, make_cpu_backend());
  CalibrateOptions options;
  options.free.fill(false);
  EXPECT_THROW(calibrate(cost, options), Error);
  options.free[kX] = true;
  options.max_evaluations = 0;
  EXPECT_THROW(calibrate(cost, options), Error);
}
