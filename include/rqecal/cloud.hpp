#pragma once
// The kinematic chain: lidar points pushed into the world frame, with the egomotion pose
// covariance propagated to each point.
//   p_G = s * t_k + R_k * q,  q = R_C_L * p_L + t_C_L
//   Pose perturbation (dt, dtheta): t = t_k + dt (egomotion units), R = Exp(dtheta) * R_k
//   J = d p_G / d(dt, dtheta) = [ s * I, -[R_k q]x ],  Sigma = J Q J^T
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

#include "rqecal/calibration.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/lidar.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

// Symmetric 3x3 matrix, upper triangle: xx, xy, xz, yy, yz, zz.
using SymMat3 = std::array<double, 6>;

inline SymMat3 to_sym(const Eigen::Matrix3d& S) {
  return {S(0, 0), S(0, 1), S(0, 2), S(1, 1), S(1, 2), S(2, 2)};
}
inline Eigen::Matrix3d from_sym(const SymMat3& c) {
  Eigen::Matrix3d S;
  S << c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5];
  return S;
}

struct WorldCloud {
  std::vector<Eigen::Vector3d> p_G;  // metres
  std::vector<SymMat3> cov;          // point covariance, m^2
  std::vector<std::uint32_t> scan;   // index of the point's scan in the LidarLog
  std::size_t scans_used = 0;
  std::size_t scans_dropped = 0;  // scans whose stamp + time offset lies outside the poses
  // Set by project() when it wrote every covariance as zero (no pose or range noise); false says
  // nothing, and a reader that needs to know scans cov.
  bool zero_covariance = false;
  // Nonzero: cov holds the same values at every evaluation with this tag (the plane kernel's
  // metric, constant for a stage), so a backend may keep what it derived from it. 0, as
  // project() leaves it: cov may have changed.
  std::uint64_t cov_tag = 0;

  std::size_t size() const { return p_G.size(); }
  // Throws rqecal::Error unless p_G, cov and scan have the same length.
  void check_consistent() const;
};

// Where a cloud's points were when a neighbour structure was built with a skin (pairs within
// radius + skin, or cells of that edge): it still finds every pair within the radius while the
// same scans are projected and no point has moved more than skin / 2.
class SkinAnchor {
 public:
  void set(const WorldCloud& cloud, double skin);  // skin <= 0: holds nothing
  bool holds(const WorldCloud& cloud, double skin) const;

 private:
  std::vector<Eigen::Vector3d> at_;
  std::vector<std::uint32_t> scans_;
  double skin_ = 0;
};

// Q = diag(pos^2 I, rot^2 I): pos in egomotion units, rot in radians.
Matrix6d pose_covariance(double sigma_pos, double sigma_rot);

// d p_G / d(dt, dtheta) for a point q = R_C_L p_L + t_C_L seen from pose rotation R_k.
Eigen::Matrix<double, 3, 6> point_jacobian(const Eigen::Matrix3d& R_k, const Eigen::Vector3d& q,
                                           double scale);

// Projects every scan whose pose can be interpolated; reuses the buffers of `cloud`. Each point's
// covariance is J Q J^T, plus range_sigma^2 b b^T along its beam b (lidar range noise, m).
void project(const LidarLog& log, const Trajectory& trajectory, const Calibration& calib,
             const Matrix6d& Q, WorldCloud* cloud, double range_sigma = 0);

}  // namespace rqecal
