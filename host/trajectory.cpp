#include "rqecal/trajectory.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"

namespace rqecal {

Trajectory::Trajectory(std::vector<Pose> poses) : poses_(std::move(poses)) {}

bool Trajectory::interpolate(double t, Eigen::Quaterniond* q_G_C, Eigen::Vector3d* t_G_C) const {
  if (!covers(t)) return false;
  // First pose with stamp > t; the bracket is [b - 1, b].
  auto b = std::upper_bound(poses_.begin(), poses_.end(), t,
                            [](double value, const Pose& p) { return value < p.stamp; });
  if (b == poses_.end()) {  // t == end_time()
    *q_G_C = poses_.back().q_G_C;
    *t_G_C = poses_.back().t_G_C;
    return true;
  }
  const Pose& p1 = *b;
  const Pose& p0 = *(b - 1);
  const double alpha = (t - p0.stamp) / (p1.stamp - p0.stamp);
  *t_G_C = (1 - alpha) * p0.t_G_C + alpha * p1.t_G_C;
  *q_G_C = p0.q_G_C.slerp(alpha, p1.q_G_C);  // Eigen's slerp takes the shorter arc
  return true;
}

using Matrix5d = Eigen::Matrix<double, 5, 5>;

Trajectory smooth_trajectory(const Trajectory& trajectory, double window_sigma) {
  if (!(window_sigma > 0) || !std::isfinite(window_sigma)) {
    throw Error("pose smoothing window must be positive, got " + std::to_string(window_sigma));
  }
  const std::vector<Pose>& in = trajectory.poses();
  std::vector<Pose> out = in;
  const double reach = 3 * window_sigma;
  std::size_t lo = 0, hi = 0;  // window [lo, hi) slides with k
  for (std::size_t k = 0; k < in.size(); ++k) {
    const double t = in[k].stamp;
    while (in[lo].stamp < t - reach) ++lo;
    while (hi < in.size() && in[hi].stamp <= t + reach) ++hi;
    const Eigen::Matrix3d R_k = in[k].q_G_C.toRotationMatrix();
    Matrix5d normal = Matrix5d::Zero();
    Eigen::Matrix<double, 5, 3> rhs_t = Eigen::Matrix<double, 5, 3>::Zero(), rhs_r = rhs_t;
    for (std::size_t j = lo; j < hi; ++j) {
      const double tau = (in[j].stamp - t) / window_sigma;  // scaled for conditioning
      const double w = std::exp(-0.5 * tau * tau);
      const double tau2 = tau * tau;
      Eigen::Matrix<double, 5, 1> basis;
      basis << 1, tau, tau2, tau2 * tau, tau2 * tau2;
      normal += w * basis * basis.transpose();
      const Eigen::AngleAxisd dR(R_k.transpose() * in[j].q_G_C.toRotationMatrix());
      rhs_t += w * basis * in[j].t_G_C.transpose();
      rhs_r += w * basis * (dR.angle() * dR.axis()).transpose();
    }
    // With fewer than five poses in the window the fit is underdetermined: keep the pose.
    if (hi - lo < 5) continue;
    const Eigen::LDLT<Matrix5d> solver(normal);
    const Eigen::Vector3d t_fit = solver.solve(rhs_t).row(0).transpose();
    const Eigen::Vector3d r_fit = solver.solve(rhs_r).row(0).transpose();
    out[k].t_G_C = t_fit;
    out[k].q_G_C = Eigen::Quaterniond(R_k * exp_so3(r_fit)).normalized();
  }
  return Trajectory(std::move(out));
}

double largest_turn(const Trajectory& trajectory) {
  double largest = 0;
  if (trajectory.empty()) return largest;
  const Eigen::Quaterniond first = trajectory.poses().front().q_G_C;
  for (const Pose& p : trajectory.poses()) {
    largest = std::max(largest, first.angularDistance(p.q_G_C));
  }
  return largest;
}

}  // namespace rqecal
