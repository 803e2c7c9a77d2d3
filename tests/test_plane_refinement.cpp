// The joint refinement on planar patches: it recovers a known calibration where its model holds
// (planar worlds, small noise), from a start the search could leave, and refuses what it cannot
// weigh.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/plane_refinement.hpp"
#include "rqecal/simulate.hpp"

namespace rqecal {
namespace {

SimLog quiet_log(const std::string& env) {
  SimOptions o;
  o.env = env;
  o.duration = 12;  // 4 s leave the room's pitch to a few patches: 0.04 deg off from the truth
  o.beam_step = deg2rad(1);
  o.range_noise = 0.005;
  o.pose_noise_pos = 0.002;
  o.pose_noise_rot = deg2rad(0.05);
  return simulate(o);
}

Calibration off_by(const Calibration& truth) {
  Calibration c = truth;
  c.x += 0.02;
  c.y -= 0.015;
  c.z += 0.02;
  c.roll += deg2rad(0.4);
  c.pitch -= deg2rad(0.3);
  c.yaw += deg2rad(0.5);
  c.scale *= 1.02;
  return c;
}

// x .. scale free; the time offset held.
std::array<bool, kNumParams> seven_free() {
  std::array<bool, kNumParams> free{};
  for (int p = 0; p <= kScale; ++p) free[p] = true;
  return free;
}

TEST(PlaneRefinement, RecoversTheCalibrationInPlanarWorlds) {
  for (const std::string env : {"room", "plane_city"}) {
    const SimLog log = quiet_log(env);
    const Trajectory raw = log.trajectory();
    const Trajectory smoothed = smooth_trajectory(raw, 0.2);
    const std::array<bool, kNumParams> free = seven_free();
    const PlaneRefinementReport r =
        refine_on_planes(log.lidar_log(), raw, smoothed, off_by(log.truth), free);
    EXPECT_GT(r.patches, 50u) << env;
    EXPECT_GT(r.returns_on_patches, r.returns / 2) << env;
    // The residual falls to the range noise's share across the patches (5 mm at most).
    ASSERT_GE(r.rms_residual.size(), 2u);
    EXPECT_LT(r.rms_residual.back(), 0.005) << env;
    EXPECT_LT(r.rms_residual.back(), r.rms_residual.front()) << env;
    EXPECT_NEAR(r.range_noise, 0.005, 0.001) << env;
    const Calibration& c = r.result;
    EXPECT_NEAR(c.x, log.truth.x, 0.002) << env;
    EXPECT_NEAR(c.y, log.truth.y, 0.002) << env;
    EXPECT_NEAR(c.z, log.truth.z, 0.004) << env;
    EXPECT_NEAR(c.roll, log.truth.roll, deg2rad(0.05)) << env;
    EXPECT_NEAR(c.pitch, log.truth.pitch, deg2rad(0.05)) << env;
    EXPECT_NEAR(c.yaw, log.truth.yaw, deg2rad(0.05)) << env;
    EXPECT_NEAR(c.scale / log.truth.scale, 1, 1.5e-3) << env;
    EXPECT_EQ(c.time_offset, log.truth.time_offset) << env;
  }
}

TEST(PlaneRefinement, SeveralVoxelGridsRecoverItToo) {
  // Each return on a patch of each of three grids, weighed a third: the same answer's accuracy,
  // about three times the patches, each return counted once in the report.
  const SimLog log = quiet_log("room");
  const Trajectory raw = log.trajectory();
  const Trajectory smoothed = smooth_trajectory(raw, 0.2);
  const std::array<bool, kNumParams> free = seven_free();
  const PlaneRefinementReport one =
      refine_on_planes(log.lidar_log(), raw, smoothed, off_by(log.truth), free);
  PlaneRefinementOptions options;
  options.voxel_grids = 3;
  const PlaneRefinementReport three =
      refine_on_planes(log.lidar_log(), raw, smoothed, off_by(log.truth), free, options);
  EXPECT_GT(three.patches, 2 * one.patches);
  EXPECT_LT(three.patches, 4 * one.patches);
  EXPECT_LE(three.returns_on_patches, three.returns);
  EXPECT_GT(three.returns_on_patches, three.returns / 2);
  EXPECT_NEAR(three.range_noise, 0.005, 0.001);
  const Calibration& c = three.result;
  EXPECT_NEAR(c.x, log.truth.x, 0.002);
  EXPECT_NEAR(c.y, log.truth.y, 0.002);
  EXPECT_NEAR(c.z, log.truth.z, 0.004);
  EXPECT_NEAR(c.roll, log.truth.roll, deg2rad(0.05));
  EXPECT_NEAR(c.pitch, log.truth.pitch, deg2rad(0.05));
  EXPECT_NEAR(c.yaw, log.truth.yaw, deg2rad(0.05));
  EXPECT_NEAR(c.scale / log.truth.scale, 1, 1.5e-3);
  options.voxel_grids = 0;
  std::string why;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("voxel_grids"), std::string::npos);
}

TEST(PlaneRefinement, HoldsWhatIsNotFree) {
  const SimLog log = quiet_log("room");
  const Trajectory raw = log.trajectory();
  const Trajectory smoothed = smooth_trajectory(raw, 0.2);
  std::array<bool, kNumParams> free{};
  free[kX] = free[kY] = free[kYaw] = true;
  const Calibration start = off_by(log.truth);
  const PlaneRefinementReport r = refine_on_planes(log.lidar_log(), raw, smoothed, start, free);
  EXPECT_EQ(r.result.z, start.z);
  EXPECT_EQ(r.result.roll, start.roll);
  EXPECT_EQ(r.result.pitch, start.pitch);
  EXPECT_EQ(r.result.scale, start.scale);
  EXPECT_NE(r.result.x, start.x);
}

TEST(PlaneRefinement, TakesTheCallersSmoothedRangesForTheSameBits) {
  const SimLog log = quiet_log("room");
  const LidarLog returns = log.lidar_log();
  const Trajectory raw = log.trajectory();
  const Trajectory smoothed = smooth_trajectory(raw, 0.2);
  const std::array<bool, kNumParams> free = seven_free();
  const PlaneRefinementOptions options;
  const LidarLog association =
      returns.smoothed_ranges(options.association_half_angle, kSameSurfaceJump);
  const PlaneRefinementReport here =
      refine_on_planes(returns, raw, smoothed, off_by(log.truth), free, options);
  const PlaneRefinementReport given =
      refine_on_planes(returns, raw, smoothed, off_by(log.truth), free, options, &association);
  EXPECT_EQ(here.result.to_array(), given.result.to_array());
  EXPECT_EQ(here.patches, given.patches);
  // Another log's returns are refused, not read past their end.
  const LidarLog thinned = association.thinned(2);
  EXPECT_THROW(refine_on_planes(returns, raw, smoothed, log.truth, free, options, &thinned), Error);
}

TEST(PlaneRefinement, RefusesPosesThatWereNotSmoothed) {
  const SimLog log = quiet_log("room");
  const Trajectory raw = log.trajectory();
  std::array<bool, kNumParams> free{};
  free[kX] = true;
  EXPECT_THROW(refine_on_planes(log.lidar_log(), raw, raw, log.truth, free), Error);
  std::vector<Pose> fewer(raw.poses().begin(), raw.poses().end() - 1);
  EXPECT_THROW(refine_on_planes(log.lidar_log(), raw, Trajectory(fewer), log.truth, free), Error);
  PlaneRefinementOptions bad;
  bad.node_spacing = 0;
  std::string why;
  EXPECT_FALSE(bad.IsValid(&why));
  EXPECT_NE(why.find("node_spacing"), std::string::npos);
}

TEST(PlaneRefinement, RecoversFromAFarTiltWithEitherFirstPatches) {
  // A start 5 and 4 deg off in roll and pitch blurs the walls the first patches are found on.
  // In the room, patches as flat as the later rounds' (the default) and looser ones in the first
  // round (first_round_flatness 0.1, which a corridor needs: docs/cost.md) both end at the truth.
  const SimLog log = quiet_log("room");
  const Trajectory raw = log.trajectory();
  const Trajectory smoothed = smooth_trajectory(raw, 0.2);
  Calibration start = off_by(log.truth);
  start.roll = log.truth.roll + deg2rad(5);
  start.pitch = log.truth.pitch - deg2rad(4);
  PlaneRefinementOptions loose;
  loose.first_round_flatness = 0.1;
  for (const PlaneRefinementOptions& options : {PlaneRefinementOptions{}, loose}) {
    const PlaneRefinementReport r =
        refine_on_planes(log.lidar_log(), raw, smoothed, start, seven_free(), options);
    const Calibration& c = r.result;
    const double flatness = options.first_round_flatness;
    EXPECT_NEAR(c.z, log.truth.z, 0.004) << flatness;
    EXPECT_NEAR(c.roll, log.truth.roll, deg2rad(0.05)) << flatness;
    EXPECT_NEAR(c.pitch, log.truth.pitch, deg2rad(0.05)) << flatness;
    EXPECT_NEAR(c.yaw, log.truth.yaw, deg2rad(0.05)) << flatness;
    EXPECT_NEAR(c.scale / log.truth.scale, 1, 1.5e-3) << flatness;
  }
  PlaneRefinementOptions options;
  options.first_round_flatness = 0;
  std::string why;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("first_round_flatness"), std::string::npos);
}

TEST(PlaneRefinement, TheFirstRoundIsLooserOnlyWhereMoreRoundsFollow) {
  PlaneRefinementOptions options;
  EXPECT_EQ(options.flatness_in_round(0), options.patch_flatness);
  options.first_round_flatness = 0.1;
  EXPECT_EQ(options.flatness_in_round(0), 0.1);
  EXPECT_EQ(options.flatness_in_round(1), options.patch_flatness);
  options.association_rounds = 1;  // the only round is the last: its patches are the answer's
  EXPECT_EQ(options.flatness_in_round(0), options.patch_flatness);
  options.association_rounds = 2;
  options.first_round_flatness = 0.01;  // never flatter than the later rounds
  EXPECT_EQ(options.flatness_in_round(0), options.patch_flatness);
}

}  // namespace
}  // namespace rqecal
