#pragma once
// Slow pose noise corrected with the lidar (docs/cost.md, "Correcting the poses with the lidar").
// Smoothing takes white high-rate pose noise away only above the motion's band; what is left is
// slow, and it moves the calibration. The lidar sees it: a world cloud built with a wrong pose
// is blurred. So the pose rotations are corrected,
//   R'(t) = Exp(theta(t)) R(t),  theta piecewise linear between nodes every node_spacing s,
// by the maximum a posteriori estimate
//   minimise  data_weight * P / |C(0)| * C(theta) + 1/2 sum_n |theta_n|^2 / s^2,
// C the point-mean cost (taper, isotropic kernel: pose and range covariances are not used), P its
// number of points, and s the prior std of a node: the white rotation noise averaged over a node
// spacing, times prior_factor (1.5). The calibration is held; calibrate_correcting_poses alternates
// the two. Positions are not corrected: their correction did not follow the true noise
// (docs/cost.md).
#include <Eigen/Core>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "rqecal/backend.hpp"
#include "rqecal/calibrate.hpp"
#include "rqecal/calibration.hpp"
#include "rqecal/cost.hpp"
#include "rqecal/lidar.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

// calibrate's default number of rounds when the poses are smoothed (none otherwise): a second
// round gained little over the study for as much time again (docs/cost.md).
constexpr int kDefaultPoseCorrectionRounds = 1;

struct PoseCorrectionOptions {
  double node_spacing = 0.25;  // s
  double data_weight = 0.03;   // the cost's weight against the prior (above)
  // The prior's margin over the white noise averaged on one node: the smoothed noise is not
  // white, and a node's hat function spans two spacings.
  double prior_factor = 1.5;
  // Research: > 0 corrects the positions too, on the same nodes, under a prior from this white
  // position noise per pose and axis (egomotion units), as for the rotations; position_axes 2
  // corrects world x and y only.
  double position_noise = 0;
  int position_axes = 3;
  // Research: take out of the correction what the calibration itself could explain: the
  // rotations' least-squares fit by R(t_n) a (an extrinsic rotation), and the positions' by
  // b + R(t_n) c + d t(t_n) (offset, lever arm, scale).
  bool project_out_calibration = false;
  // Research: the calibration's seven parameters (x, y, z, roll, pitch, yaw, scale) are free in
  // the correction too, with no prior, so that the prior alone says which slow motion is the
  // extrinsic's and which the noise's; the search after the correction starts from that
  // calibration.
  bool joint_calibration = false;
  // Research: the correction's cost uses the plane kernel where the search's does
  // (CostOptions::plane_kernel; normals found at the correction's start and held); false: the
  // isotropic kernel always.
  bool plane_kernel = false;
  // Research: the scan gap of the correction's pairs; 0: the cost's own.
  std::uint32_t min_scan_gap = 0;
  // The lidar points the correction uses: every stride-th of those the final search uses. 0
  // (calibrate_correcting_poses only): the smallest stride that leaves at most max_pairs of the
  // final evaluation's pairs (they fall as the stride squared), which bounds its time.
  std::size_t stride = 0;
  double max_pairs = 1.5e6;
  int max_evaluations = 200;  // of the cost and its gradient (L-BFGS)
  // calibrate_correcting_poses searches again only when the correction moves the points by at
  // least this many kernel sigmas, rms: less cannot move the result much, and the search costs
  // as much as the first one's last stage (the room logs, docs/cost.md).
  double min_shift = 0.1;
  bool IsValid(std::string* why) const;
};

// A rotation correction theta_n (rad, world axes) at t0 + n * spacing, linear between nodes and
// held beyond the ends.
struct PoseCorrection {
  double t0 = 0;
  double spacing = 1;
  std::vector<Eigen::Vector3d> theta;
  std::vector<Eigen::Vector3d> delta;  // position corrections (egomotion units); empty: none

  // Zero rotations on nodes `spacing` apart over the trajectory's span (at least two nodes).
  static PoseCorrection zero_over(const Trajectory& trajectory, double spacing);

  // The node n before t and the weight of node n + 1 (at least two nodes; clamped at the ends).
  void bracket(double t, std::size_t* node, double* weight) const;
  Eigen::Vector3d at(double t) const;
  Eigen::Vector3d delta_at(double t) const;
  Trajectory apply(const Trajectory& trajectory) const;
  double rms_deg() const;  // over nodes and axes

 private:
  Eigen::Vector3d interpolated(const std::vector<Eigen::Vector3d>& values, double t) const;
};

// The MAP objective above over u = theta / prior_std (so that the prior is |u|^2 / 2), with its
// gradient, for a fixed calibration: u holds theta_n's three axes for node after node. The cost's
// weight is fixed at the first call: data_weight * (points) / |C| there.
class PoseCorrectionObjective {
 public:
  // `nodes` gives the node times (t0, spacing, theta.size()); its values are not used.
  PoseCorrectionObjective(const LidarLog& log, const Trajectory& trajectory,
                          const Calibration& calib, const CostOptions& cost_options,
                          const PoseCorrection& nodes, double prior_std, double data_weight,
                          double position_prior_std = 0, int position_axes = 3,
                          bool joint_calibration = false);
  ~PoseCorrectionObjective();
  std::size_t size() const;                          // 3 per node
  double operator()(const double* u, double* grad);  // grad may be null
  PoseCorrection correction(const double* u) const;
  Calibration calibration(const double* u) const;  // the given one unless joint_calibration
  int evaluations() const;
  double rms_shift(const PoseCorrection& c);  // how far c moves the points, rms, m

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
  double data_weight_;
};

// The std deviation of white rotation noise per pose, per axis (rad), from what smoothing took
// away: the rms over poses and axes of log(R_raw R_smoothed^T). 0 for a single pose.
double white_rotation_noise(const Trajectory& raw, const Trajectory& smoothed);
// The same for positions: the rms over poses and axes of t_raw - t_smoothed (egomotion units).
double white_position_noise(const Trajectory& raw, const Trajectory& smoothed);

// Research and tests: what the estimator aims at. The slow residual of `smoothed` against the
// noise-free `truth` (the same stamps) on nodes `spacing` apart: the hat-weighted means of
// log(R_true R_smoothed^T) (theta) and of t_true - t_smoothed (delta). Its apply(smoothed)
// leaves only the noise faster than the nodes.
PoseCorrection true_slow_residual(const Trajectory& smoothed, const Trajectory& truth,
                                  double spacing);

struct PoseCorrectionReport {
  PoseCorrection correction;
  Calibration calibration;  // the given one unless options.joint_calibration
  double prior_std = 0;    // rad per node
  double position_prior_std = 0;  // egomotion units per node; 0: positions not corrected
  std::size_t stride = 1;  // of the returns it was given
  double rms_shift = 0;    // how far the correction moves the points it used, rms, m
  int evaluations = 0;
  double initial_objective = 0, final_objective = 0;
  std::string termination;
  double seconds = 0;
};

// The correction of `trajectory` (already smoothed) for the calibration `calib`, with kernel
// cost_options.sigma, radius cost_options.radius (0: derived as CostFunction does) and gap
// cost_options.min_scan_gap. rotation_noise: white noise per pose and axis, rad; 0 returns no
// correction. options.stride must be at least 1 here.
PoseCorrectionReport estimate_pose_correction(const LidarLog& log, const Trajectory& trajectory,
                                              const Calibration& calib,
                                              const CostOptions& cost_options,
                                              double rotation_noise,
                                              const PoseCorrectionOptions& options);

// calibrate_coarse_to_fine, then up to `rounds` times: the correction for the result so far,
// and, unless it moves the points less than options.min_shift kernel sigmas, the last stage's
// search again on the corrected poses, from that result and in the same box. The
// report's effort counts every search, and its seconds the corrections too; its final cost is
// on the last corrected poses.
struct CorrectedCalibrationReport {
  CalibrationReport calibration;
  CalibrationReport before_correction;
  std::vector<PoseCorrectionReport> corrections;  // one per round
  std::vector<Calibration> round_results;         // the search's result after each round
                                                  // that searched again
};
CorrectedCalibrationReport calibrate_correcting_poses(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& cost_options,
    const std::vector<KernelStage>& stages, const CalibrateOptions& options,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend, int rounds,
    double rotation_noise, const PoseCorrectionOptions& correction_options);

}  // namespace rqecal
