// End to end: a simulated room log with a known calibration, calibrated from a start 5 cm and 5
// degrees away on every axis, scale held at the truth.
#include <gtest/gtest.h>

#include <limits>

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

// A tiny default room log, with its scans and poses, for the tests that only exercise the
// search's mechanics.
struct ShortLog {
  SimLog log;
  LidarLog scans;
  Trajectory poses;
};
ShortLog short_log(double duration) {
  SimOptions sim;
  sim.duration = duration;
  sim.beam_step = deg2rad(2);
  ShortLog s{simulate(sim), {}, {}};
  s.scans = s.log.lidar_log();
  s.poses = s.log.trajectory();
  return s;
}

// An 8 s room log (1 degree beams to keep the test short), truth 10 cm / 5 degrees from zero.
SimLog room_log(bool noisy_poses) {
  SimOptions sim;
  sim.env = "room";
  sim.seed = 3;
  sim.duration = 8;
  sim.beam_step = deg2rad(1);
  if (!noisy_poses) sim.pose_noise_pos = sim.pose_noise_rot = 0;
  return simulate(sim);
}

// 5 cm and 5 degrees off on every axis: 8.7 cm and 8.9 degrees in all.
Calibration start_from(const Calibration& truth) {
  Calibration c = truth;
  c.x += 0.05;
  c.y -= 0.05;
  c.z += 0.05;
  c.roll += deg2rad(5);
  c.pitch -= deg2rad(5);
  c.yaw += deg2rad(5);
  return c;
}

// A search from start_from(truth) with at most `max_evaluations` and `restarts` further rounds.
CalibrateOptions search_from_start(const SimLog& log, int max_evaluations, int restarts) {
  CalibrateOptions options;
  options.initial = start_from(log.truth);
  options.max_evaluations = max_evaluations;
  options.restarts = restarts;
  return options;
}

struct Outcome {
  CalibrationReport report;
  double truth_cost;
  double translation_error, rotation_error_deg;
};

Outcome calibrate_room(const SimLog& log, CostKind kind) {
  const LidarLog scans = log.lidar_log();
  const Trajectory poses = log.trajectory();
  CostOptions cost_options;
  cost_options.sigma = 0.05;
  cost_options.radius = 0.15;
  cost_options.kind = kind;
  CostFunction cost(scans, poses, cost_options, make_opencl_backend());
  CalibrateOptions options;
  options.initial = start_from(log.truth);
  Outcome o{calibrate(cost, options), cost.evaluate(log.truth).cost, 0, 0};
  o.translation_error = translation_error(o.report.result, log.truth);
  o.rotation_error_deg = rotation_error_deg(o.report.result, log.truth);
  std::printf("%s cost: %.1f mm %.2f deg from the truth after %d evaluations (%s)\n",
              cost_kind_name(kind), 1000 * o.translation_error, o.rotation_error_deg,
              o.report.evaluations, o.report.termination.c_str());
  return o;
}

}  // namespace

// The paper's cost with the paper's pose noise (5 cm / 1 degree): the search must find a cost no
// higher than the truth's. It does not end nearer the truth: on these logs the paper's minimum
// lies far off (measured: 31 cm and 15 degrees, at the search box's edge in z and pitch; with
// noise-free poses 11 cm and 5 degrees). That is the cost's bias, not the search's (docs/cost.md).
TEST(Calibrate, PaperCostSearchEndsBelowTheTruthsCost) {
  const SimLog log = room_log(true);
  const Outcome o = calibrate_room(log, CostKind::kPaper);
  EXPECT_LE(o.report.final_cost, o.truth_cost);
  EXPECT_LT(o.report.final_cost, o.report.initial_cost);
  EXPECT_EQ(o.report.result.scale, log.truth.scale);  // held
  EXPECT_EQ(o.report.result.time_offset, 0.0);
}

// The mean cost over pairs of scans 20 or more apart, noise-free poses: the search ends nearer
// the truth than it started. Measured: 49 mm and 2.5 degrees (from 87 mm and 8.9 degrees); the
// bounds leave about 20 % margin. Still centimetres: see docs/cost.md.
TEST(Calibrate, MeanCostSearchEndsNearerTheTruth) {
  const SimLog log = room_log(false);
  const Outcome o = calibrate_room(log, CostKind::kMean);
  EXPECT_LE(o.report.final_cost, o.truth_cost);
  const Calibration start = start_from(log.truth);
  EXPECT_LT(o.translation_error, translation_error(start, log.truth));
  EXPECT_LT(o.rotation_error_deg, rotation_error_deg(start, log.truth));
  EXPECT_LT(o.translation_error, 0.06);
  EXPECT_LT(o.rotation_error_deg, 3.2);
}

TEST(Calibrate, CoarseToFineAddsUpItsStages) {
  const ShortLog s = short_log(3);
  const auto& [log, scans, poses] = s;
  const CalibrateOptions options = search_from_start(log, 60, 0);
  const CostOptions cost_options;
  const auto backend = [] { return make_opencl_backend(); };
  const CalibrationReport r = calibrate_coarse_to_fine(
      scans, poses, cost_options, {{0.2, 0.6}, {0.05, 0.15}}, options, backend);
  EXPECT_GT(r.evaluations, 60);  // both stages ran
  EXPECT_LE(r.evaluations, 120);
  EXPECT_LT(r.final_cost, r.initial_cost);
  EXPECT_EQ(r.final_evaluation.radius, 0.15);
  EXPECT_THROW(calibrate_coarse_to_fine(scans, poses, cost_options, {}, options, backend), Error);
}

TEST(Calibrate, AStageMayHoldItsOwnRestarts) {
  const ShortLog s = short_log(3);
  const auto& [log, scans, poses] = s;
  const CalibrateOptions options = search_from_start(log, 200, 2);
  KernelStage once{0.05, 0.15};
  once.restarts = 0;
  const CalibrationReport r = calibrate_coarse_to_fine(scans, poses, CostOptions{}, {once}, options,
                                                       [] { return make_opencl_backend(); });
  EXPECT_EQ(r.rounds, 1);
  EXPECT_LT(r.evaluations, options.max_evaluations);  // ended on its tolerance, in one round
}

TEST(Calibrate, TheBestPointIsNotEvaluatedAgain) {
  const ShortLog s = short_log(2);
  const auto& [log, scans, poses] = s;
  CostFunction cost(scans, poses, CostOptions{}, make_opencl_backend());
  CalibrateOptions options = search_from_start(log, 150, 2);
  // The progress hears every call of the cost; count them, and those of the best point so far.
  int calls = 0, repeats_of_best = 0;
  Calibration best;
  double best_cost = std::numeric_limits<double>::infinity();
  options.progress = [&](const CalibrationProgress& p) {
    ++calls;
    if (best_cost < std::numeric_limits<double>::infinity() &&
        p.current.to_array() == best.to_array()) {
      ++repeats_of_best;
    }
    if (p.cost < best_cost) {
      best_cost = p.cost;
      best = p.current;
    }
  };
  const CalibrationReport r = calibrate(cost, options);
  EXPECT_EQ(repeats_of_best, 0);
  EXPECT_EQ(calls, r.evaluations);
  // BOBYQA's first point is the start, already evaluated for initial_cost.
  EXPECT_GE(r.repeated_evaluations, 1);
  EXPECT_EQ(r.final_cost, best_cost);
  EXPECT_EQ(r.result.to_array(), best.to_array());
}

TEST(Calibrate, StartOnTheBoxFaceIsAccepted) {
  const ShortLog s = short_log(1);
  const auto& [log, scans, poses] = s;
  CostFunction cost(scans, poses, CostOptions{}, make_opencl_backend());
  CalibrateOptions options;
  options.free.fill(false);
  options.free[kZ] = true;
  options.max_evaluations = 8;
  Calibration centre = log.truth;
  centre.z = 0.1;
  options.box_centre = centre;
  // On the face, and one ulp beyond it, as a stage that ended on the face may hand over.
  for (const double z :
       {0.1 + options.max_translation, std::nextafter(0.1 + options.max_translation, 1.0)}) {
    options.initial = log.truth;
    options.initial.z = z;
    const CalibrationReport r = calibrate(cost, options);
    EXPECT_LE(r.final_cost, r.initial_cost);
    EXPECT_LE(r.result.z, z);
  }
}

TEST(Calibrate, InvalidOptionsAreReported) {
  const ShortLog s = short_log(1);
  const auto& [log, scans, poses] = s;
  CostFunction cost(scans, poses, CostOptions{}, make_cpu_backend());
  CalibrateOptions options;
  options.free.fill(false);
  EXPECT_THROW(calibrate(cost, options), Error);
  options.free[kX] = true;
  options.max_evaluations = 0;
  EXPECT_THROW(calibrate(cost, options), Error);
  options.max_evaluations = 10;
  Calibration far;
  far.x = 1.0;  // the box around it (+-0.3 m) leaves the initial x = 0 outside
  options.box_centre = far;
  EXPECT_THROW(calibrate(cost, options), Error);
}

// The longest side of the world cloud at the box's corners (translation, rotation and scale at
// their limits, 2^7 of them) and at its centre, projected: the bound must hold for each.
TEST(Calibrate, WorldExtentBoundHoldsAtTheSearchBoxsCorners) {
  const ShortLog s = short_log(4);
  CalibrateOptions options;
  options.initial = s.log.truth;
  const double bound = world_extent_bound(s.scans, s.poses, options);
  double widest = 0;
  WorldCloud cloud;
  for (int corner = 0; corner <= 1 << 7; ++corner) {
    Calibration c = options.initial;
    if (corner < 1 << 7) {
      const auto sign = [corner](int bit) { return (corner >> bit & 1) ? 1.0 : -1.0; };
      c.x += sign(0) * options.max_translation;
      c.y += sign(1) * options.max_translation;
      c.z += sign(2) * options.max_translation;
      c.roll += sign(3) * options.max_rotation;
      c.pitch += sign(4) * options.max_rotation;
      c.yaw += sign(5) * options.max_rotation;
      c.scale *= 1 + sign(6) * options.max_scale_change;
    }
    project(s.scans, s.poses, c, Matrix6d::Zero(), &cloud);
    Eigen::Vector3d lo = cloud.p_G.front(), hi = lo;
    for (const Eigen::Vector3d& p : cloud.p_G) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    widest = std::max(widest, (hi - lo).maxCoeff());
  }
  EXPECT_LE(widest, bound);
  EXPECT_GT(widest, 0.5 * bound);  // a bound, not a guess far above
}

// A float grid takes the room; a trajectory 2 km long it does not, nor a lidar reaching 600 m.
TEST(Calibrate, FloatGridFitsTheRoomButNotAKilometreTrack) {
  const ShortLog s = short_log(2);
  CalibrateOptions options;
  options.initial = s.log.truth;
  const CostOptions cost;
  const std::vector<KernelStage> stages = default_coarse_stages(cost.sigma, cost.radius);
  EXPECT_TRUE(float_grid_fits(s.scans, s.poses, options, cost, stages));

  std::vector<Pose> poses = s.poses.poses();
  for (std::size_t k = 0; k < poses.size(); ++k) {
    poses[k].t_G_C.x() += 2000.0 * static_cast<double>(k) / static_cast<double>(poses.size());
  }
  EXPECT_FALSE(float_grid_fits(s.scans, Trajectory(poses), options, cost, stages));

  LidarLog far = s.scans;
  far.points_L.front() = Eigen::Vector3d(600, 0, 0);
  EXPECT_FALSE(float_grid_fits(far, s.poses, options, cost, stages));
}

// The pair budget's stride against every stride counted by brute force: the least stride from the
// minimum on whose pairs are within the budget, found in a few evaluations.
TEST(Calibrate, PairBudgetThinningTakesTheLeastStrideWithinTheBudget) {
  SimOptions sim;
  sim.duration = 3;
  sim.beam_step = deg2rad(0.5);
  const SimLog log = simulate(sim);
  const LidarLog scans = log.lidar_log();
  const Trajectory poses = log.trajectory();
  const CostOptions options;
  const auto backend = [] { return make_opencl_backend(); };
  std::vector<std::uint64_t> pairs(13);  // pairs[k]: every k-th return
  for (std::size_t k = 1; k < pairs.size(); ++k) {
    const LidarLog thinned = scans.thinned(k);
    CostFunction cost(thinned, poses, options, backend());
    pairs[k] = cost.evaluate(log.truth).pairs;
    if (k > 1) ASSERT_LT(pairs[k], pairs[k - 1]) << "stride " << k;
  }
  // Every k-th of every j-th return is every jk-th: calibrate's stages thin from the log's stride.
  EXPECT_EQ(scans.thinned(3).thinned(4).points_L, scans.thinned(12).points_L);

  for (const std::size_t min_stride : {1, 2, 3}) {
    for (std::size_t want = min_stride; want + 1 < pairs.size(); ++want) {
      for (const std::uint64_t budget : {pairs[want], pairs[want] + 1, pairs[want] - 1}) {
        std::size_t expected = min_stride;
        while (pairs[expected] > budget) ++expected;
        const PairBudgetThinning t =
            stride_for_pair_budget(scans, poses, options, log.truth, budget, min_stride, backend);
        EXPECT_EQ(t.stride, expected) << "budget " << budget << ", from " << min_stride;
        EXPECT_EQ(t.pairs, pairs[t.stride]);
        EXPECT_LE(t.evaluations, expected == min_stride ? 1 : 4);
      }
    }
  }
}
