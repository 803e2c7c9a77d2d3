#pragma once
// Egomotion poses T_G_C(k) with timestamps, in egomotion units, and their interpolation.
#include <Eigen/Geometry>
#include <vector>

namespace rqecal {

struct Pose {
  double stamp = 0;  // seconds
  Eigen::Quaterniond q_G_C{1, 0, 0, 0};
  Eigen::Vector3d t_G_C{0, 0, 0};  // egomotion units
};

class Trajectory {
 public:
  Trajectory() = default;
  // Poses must have strictly increasing stamps and unit quaternions (checked by the loaders).
  explicit Trajectory(std::vector<Pose> poses);

  const std::vector<Pose>& poses() const { return poses_; }
  bool empty() const { return poses_.empty(); }
  double begin_time() const { return poses_.front().stamp; }
  double end_time() const { return poses_.back().stamp; }

  // Whether t lies within [begin_time(), end_time()], where interpolate gives a pose.
  bool covers(double t) const { return !poses_.empty() && t >= begin_time() && t <= end_time(); }
  // Pose at time t between the two bracketing poses: linear in translation, slerp in rotation.
  // Returns false where !covers(t).
  bool interpolate(double t, Eigen::Quaterniond* q_G_C, Eigen::Vector3d* t_G_C) const;

 private:
  std::vector<Pose> poses_;
};

// Pose preprocessing for noisy high-rate egomotion (white noise at 200 Hz, say): every pose is
// replaced by a local quartic fit, weighted by a Gaussian window of std deviation
// `window_sigma` seconds (cut at 3 sigma), to the positions and to the rotation vectors
// log(R_k^T R_j) of its neighbours. Polynomial motion up to degree 4 and constant-rate rotation
// about a fixed axis pass unchanged; a quadratic fit would shrink fast motion (about
// (omega sigma)^4 / 8) and so bias the scale. Correlated noise and drift are not removed.
Trajectory smooth_trajectory(const Trajectory& trajectory, double window_sigma);

// The largest rotation, rad, of any pose from the first. Where the platform does not turn, the
// lidar's position in the egomotion frame moves every point by the same R t and leaves the
// cloud's shape as it is, so a log without turns cannot calibrate x, y and z.
double largest_turn(const Trajectory& trajectory);

}  // namespace rqecal
