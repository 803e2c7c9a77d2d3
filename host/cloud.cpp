#include "rqecal/cloud.hpp"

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
  at_ = skin_ > 0 ? cloud.p_G : std::vector<Eigen::Vector3d>{};
  scans_ = skin_ > 0 ? cloud.scan : std::vector<std::uint32_t>{};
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
  cloud->p_G.clear();
  cloud->cov.clear();
  cloud->scan.clear();
  cloud->scans_used = 0;
  cloud->scans_dropped = 0;
  const Eigen::Matrix3d R_C_L = calib.R_C_L();
  const Eigen::Vector3d t_C_L = calib.t_C_L();
  const bool has_covariance = !Q.isZero(0);
  const double range_var = range_sigma * range_sigma;
  for (std::size_t k = 0; k < log.num_scans(); ++k) {
    Eigen::Quaterniond q_G_C;
    Eigen::Vector3d t_G_C;
    if (!trajectory.interpolate(log.stamps[k] + calib.time_offset, &q_G_C, &t_G_C)) {
      ++cloud->scans_dropped;
      continue;
    }
    ++cloud->scans_used;
    const Eigen::Matrix3d R_k = q_G_C.toRotationMatrix();
    const Eigen::Vector3d origin = calib.scale * t_G_C;
    for (std::size_t n = log.scan_begin[k]; n < log.scan_begin[k + 1]; ++n) {
      const Eigen::Vector3d q = R_C_L * log.points_L[n] + t_C_L;
      cloud->p_G.push_back(origin + R_k * q);
      cloud->scan.push_back(static_cast<std::uint32_t>(k));
      SymMat3 c{0, 0, 0, 0, 0, 0};
      if (has_covariance || range_var > 0) {
        Eigen::Matrix3d S = Eigen::Matrix3d::Zero();
        if (has_covariance) {
          const Eigen::Matrix<double, 3, 6> J = point_jacobian(R_k, q, calib.scale);
          S = J * Q * J.transpose();
        }
        const double range = range_var > 0 ? log.points_L[n].norm() : 0.0;
        if (range > 0) {
          const Eigen::Vector3d b = R_k * (R_C_L * log.points_L[n]) / range;
          S += range_var * b * b.transpose();
        }
        c = {S(0, 0), S(0, 1), S(0, 2), S(1, 1), S(1, 2), S(2, 2)};
      }
      cloud->cov.push_back(c);
    }
  }
}

}  // namespace rqecal
