#include "rqecal/trajectory.hpp"

#include <algorithm>

namespace rqecal {


Trajectory::Trajectory(std::vector<Pose> poses) : poses_(std::move(poses)) {}

bool Trajectory::interpolate(double t, Eigen::Quaterniond* q_G_C, Eigen::Vector3d* t_G_C) const {
  if (poses_.empty() || !(t >= begin_time() && t <= end_time())) return false;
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

}  // namespace rqecal
