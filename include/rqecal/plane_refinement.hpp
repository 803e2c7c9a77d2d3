#pragma once
// The calibration refined together with the trajectory on the world's planar patches
// (docs/cost.md, "Refining on planes"): a joint Gauss-Newton on the model of bench/crb.py, whose
// Cramer-Rao bound it comes near.
// - Each return lies on a planar patch, whose offset and tilt are unknown; its residual is its
//   distance across the patch, with the range noise along its beam.
// - The trajectory is the smoothed one corrected on nodes every node_spacing s (position and
//   rotation, linear between nodes, as PoseCorrection). The raw poses observe it with their
//   white noise, and a smoothness prior weighs the correction's second differences.
// - The calibration's free parameters have no prior.
// Least squares on such residuals is biased: a tilt that makes the beams graze their patches
// projects less of the range noise on the normals. So each residual's expected square from
// that noise, sigma^2 (n . b)^2, is subtracted (an errors-in-variables correction).
#include <array>
#include <cstddef>
#include <string>
#include <vector>

#include "rqecal/calibration.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/lidar.hpp"
#include "rqecal/pose_correction.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

struct PlaneRefinementOptions {
  double node_spacing = 0.05;  // s; 0.25 s leaves tilt between nodes that moves far returns
  // The smoothness prior: each node's second difference weighs as this many raw poses.
  double smoothness = 1e3;
  // Patches: voxels of patch_size m (aligned with the first scan's pose, turned and shifted from
  // it by a fixed generic amount), halved up to patch_levels - 1 times until their returns
  // (ranges smoothed over +-association_half_angle) are planar: the smallest principal std at
  // most patch_flatness and the middle one at least that (a patch, not a line).
  double patch_size = 1.0;
  int patch_levels = 3;
  std::size_t patch_min_points = 30;
  double patch_flatness = 0.04;  // m
  // The first association round's flatness (m; at most patch_flatness: the same in every round),
  // where there are more rounds. A start a degree or two off blurs the walls, and patches as flat
  // as patch_flatness leave out the returns that would correct it: 0.1 took a corridor's tilt
  // from 1.6 to 0.1 deg off, but cost the paper's study 0.02 deg of pitch (docs/cost.md,
  // "Harder worlds"), so it is not the default.
  double first_round_flatness = 0.04;
  // A flat voxel's returns farther from its plane than this many robust stds (1.4826 x their
  // median distance), left out and the plane fitted again, twice (0: none). Another surface's
  // returns that a voxel still passes as flat with (a corner's floor beside a wall) lie off the
  // plane on one side in every scan and bias the tilt: 3 halved a room log's pitch bias, but cost
  // another simulator's street roll, as flatter patches do, so it is not the default
  // (docs/cost.md, "Trimming the patches").
  double patch_trim = 0;
  double association_half_angle = deg2rad(4);
  // Grids of voxels, each placed apart from the others; each return lies on a patch of each,
  // weighed 1 / voxel_grids. first_voxel_grid picks the placements (research).
  int voxel_grids = 1;
  int first_voxel_grid = 0;
  int iterations = 3;  // Gauss-Newton steps per association round
  // The patches are found again on the refined cloud this many times less one: a start a few
  // tenths of a degree off blurs the cloud the first patches are found on.
  int association_rounds = 2;
  // Beyond this many nodes the spacing widens (500 s and longer at 0.05 s): each patch keeps a
  // row of its Schur term per node it spans, 3 x 6 x 8 bytes.
  std::size_t max_nodes = 10000;
  // The patches' flatness in association round `round` (0: the first).
  double flatness_in_round(int round) const {
    return round == 0 && association_rounds > 1 && first_round_flatness > patch_flatness
               ? first_round_flatness
               : patch_flatness;
  }
  bool IsValid(std::string* why) const;
};

struct PlaneRefinementReport {
  Calibration start, result;
  PoseCorrection correction;  // of the smoothed poses, positions in egomotion units
  // Of the last round; returns_on_patches is the grids' mean, patches their sum.
  std::size_t returns = 0, returns_on_patches = 0, patches = 0;
  std::size_t returns_gated = 0;  // on patches, left out of the last step: far off their patch
  double range_noise = 0;         // m, along the beam: from the residuals, at the last step
  double position_noise = 0;      // egomotion units, and rad: what pose smoothing took away
  double rotation_noise = 0;
  std::vector<double> rms_residual;  // m, across the patches (not gated), before each step and
                                     // after the last
  std::vector<int> solver_iterations;  // conjugate gradient steps, per Gauss-Newton step
  double seconds = 0;
};

// Refines `start` (its free parameters among x .. scale; the time offset is held) on `returns`,
// the raw lidar returns, with `raw_poses` and `smoothed_poses` (the same stamps). Throws
// rqecal::Error on invalid options, trajectories of different lengths, poses that were not
// smoothed (no noise to weigh them by), or fewer than 100 returns on patches.
// `association`, where the caller has it, is `returns` as
// returns.smoothed_ranges(options.association_half_angle, kSameSurfaceJump) gives them, so that
// they are not smoothed again (nullptr: smoothed here).
PlaneRefinementReport refine_on_planes(const LidarLog& returns, const Trajectory& raw_poses,
                                       const Trajectory& smoothed_poses, const Calibration& start,
                                       const std::array<bool, kNumParams>& free,
                                       const PlaneRefinementOptions& options = {},
                                       const LidarLog* association = nullptr);

}  // namespace rqecal
