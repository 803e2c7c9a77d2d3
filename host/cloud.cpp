#include "rqecal/cloud.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "parallel.hpp"
#include "rqecal/error.hpp"

namespace rqecal {

void WorldCloud::check_consistent() const {
  if (cov.size() != p_G.size() || scan.size() != p_G.size()) {
    throw Error("world cloud: " + std::to_string(p_G.size()) + " points but " +
                std::to_string(cov.size()) + " covariances and " + std::to_string(scan.size()) +
                " scan indices");
  }
}

void SkinAnchor::set(const WorldCloud& cloud, double skin) {
  skin_ = skin > 0 ? skin : 0;
  // assign() keeps the buffers: a fresh copy at every build paid for its pages (the sparse
  // 1 M-point grid build 51.6 -> 48.1 ms, bench/RESULTS.md).
  if (skin_ > 0) {
    at_.assign(cloud.p_G.begin(), cloud.p_G.end());
    scans_.assign(cloud.scan.begin(), cloud.scan.end());
  } else {
    at_.clear();
    scans_.clear();
  }
}

bool SkinAnchor::holds(const WorldCloud& cloud, double skin) const {
  if (!(skin_ > 0) || skin != skin_ || at_.size() != cloud.size()) return false;
  if (scans_ != cloud.scan) return false;     // another set of scans overlaps the poses
  const double limit = 0.25 * skin_ * skin_;  // (skin / 2)^2
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    if ((cloud.p_G[i] - at_[i]).squaredNorm() > limit) return false;
  }
  return true;
}

Matrix6d pose_covariance(double sigma_pos, double sigma_rot) {
  Matrix6d Q = Matrix6d::Zero();
  Q.diagonal() << Eigen::Vector3d::Constant(sigma_pos * sigma_pos),
      Eigen::Vector3d::Constant(sigma_rot * sigma_rot);
  return Q;
}

Eigen::Matrix<double, 3, 6> point_jacobian(const Eigen::Matrix3d& R_k, const Eigen::Vector3d& q,
                                           double scale) {
  Eigen::Matrix<double, 3, 6> J;
  J.leftCols<3>() = scale * Eigen::Matrix3d::Identity();
  J.rightCols<3>() = -skew(R_k * q);  // d(Exp(dtheta) R_k q) / d dtheta at 0
  return J;
}

void project(const LidarLog& log, const Trajectory& trajectory, const Calibration& calib,
             const Matrix6d& Q, WorldCloud* cloud, double range_sigma) {
  // First the scans' poses, then their points into place, scans split over two threads.
  struct ScanPose {
    std::size_t scan, first_point;
    Eigen::Matrix3d R_k;
    Eigen::Vector3d origin;
  };
  std::vector<ScanPose> poses;
  poses.reserve(log.num_scans());
  cloud->scans_dropped = 0;
  std::size_t points = 0;
  for (std::size_t k = 0; k < log.num_scans(); ++k) {
    Eigen::Quaterniond q_G_C;
    Eigen::Vector3d t_G_C;
    if (!trajectory.interpolate(log.stamps[k] + calib.time_offset, &q_G_C, &t_G_C)) {
      ++cloud->scans_dropped;
      continue;
    }
    poses.push_back({k, points, q_G_C.toRotationMatrix(), calib.scale * t_G_C});
    points += log.scan_begin[k + 1] - log.scan_begin[k];
  }
  cloud->scans_used = poses.size();
  cloud->p_G.resize(points);
  cloud->cov.resize(points);
  cloud->scan.resize(points);
  const bool has_covariance = !Q.isZero(0);
  const double range_var = range_sigma * range_sigma;
  cloud->zero_covariance = !has_covariance && !(range_var > 0);
  cloud->cov_tag = 0;

  const Eigen::Matrix3d R_C_L = calib.R_C_L();
  const Eigen::Vector3d t_C_L = calib.t_C_L();
  // Whether a half put a point beyond kFarthest (or nan): sums of such coordinates overflow (a
  // kd-tree's split of 1e308 and 1e308 is inf). Kept without a branch on this hot path; the
  // scan is looked up only when one did.
  constexpr double kFarthest = 1e9;  // m: geodetic frames are within 1e7
  const auto near = [](const Eigen::Vector3d& p) {  // false for nan too
    return (std::abs(p.x()) <= kFarthest) & (std::abs(p.y()) <= kFarthest) &
           (std::abs(p.z()) <= kFarthest);
  };
  bool too_far[2] = {false, false};
  const auto fill = [&](int half, std::size_t begin, std::size_t end) {
    bool far = false;
    for (std::size_t s = begin; s < end; ++s) {
      const ScanPose& pose = poses[s];
      std::size_t out = pose.first_point;
      for (std::size_t n = log.scan_begin[pose.scan]; n < log.scan_begin[pose.scan + 1];
           ++n, ++out) {
        const Eigen::Vector3d q = R_C_L * log.points_L[n] + t_C_L;
        cloud->p_G[out] = pose.origin + pose.R_k * q;
        far |= !near(cloud->p_G[out]);
        cloud->scan[out] = static_cast<std::uint32_t>(pose.scan);
        SymMat3 c{0, 0, 0, 0, 0, 0};
        if (!cloud->zero_covariance) {
          Eigen::Matrix3d S = Eigen::Matrix3d::Zero();
          if (has_covariance) {
            const Eigen::Matrix<double, 3, 6> J = point_jacobian(pose.R_k, q, calib.scale);
            S = J * Q * J.transpose();
          }
          const double range = range_var > 0 ? log.points_L[n].norm() : 0.0;
          if (range > 0) {
            const Eigen::Vector3d b = pose.R_k * (R_C_L * log.points_L[n]) / range;
            S += range_var * b * b.transpose();
          }
          c = to_sym(S);
        }
        cloud->cov[out] = c;
      }
    }
    too_far[half] = far;
  };
  // Halves of the scans: about as many points each.
  in_indexed_halves(poses.size(), points >= kParallelPoints, fill);
  if (too_far[0] || too_far[1]) {
    const auto bad = static_cast<std::size_t>(
        std::find_if_not(cloud->p_G.begin(), cloud->p_G.end(), near) - cloud->p_G.begin());
    char message[256];
    std::snprintf(message, sizeof message,
                  "the scan at t = %.9g s puts returns more than %g m from the origin: the "
                  "calibration (x, y, z, scale) or the poses are too large",
                  log.stamps[cloud->scan[bad]], kFarthest);
    throw Error(message);
  }
}

}  // namespace rqecal
