#pragma once
// Lidar returns in the lidar frame L, kept flat and in acquisition order (order matters for the
// speed of the neighbour search and of the pair kernel).
#include <Eigen/Core>
#include <cstddef>
#include <vector>

namespace rqecal {

// One 2D scan, with the fields of sensor_msgs/LaserScan. Angles in radians, ranges in metres.
struct LaserScan {
  double stamp = 0;
  double angle_min = 0;
  double angle_increment = 0;
  double range_min = 0;
  double range_max = 0;
  std::vector<double> ranges;

  // A range that is nan, inf, 0, below range_min or above range_max is no return.
  bool is_return(double range) const;
};

struct LidarLog {
  std::vector<double> stamps;              // one per scan, seconds
  std::vector<std::size_t> scan_begin{0};  // scan k holds points [scan_begin[k], scan_begin[k+1])
  std::vector<Eigen::Vector3d> points_L;   // metres

  std::size_t num_scans() const { return stamps.size(); }
  std::size_t num_points() const { return points_L.size(); }
  // Appends the returns of a 2D scan; beam i at angle_min + i * angle_increment in the x-y plane.
  void add(const LaserScan& scan);
  // Appends a scan of points already in the lidar frame (3D lidars, simulators).
  void add(double stamp, const std::vector<Eigen::Vector3d>& points);
  // Every `stride`-th return of each scan (1: a copy), for coarse stages where the kernel is
  // wider than the gaps this leaves.
  LidarLog thinned(std::size_t stride) const;
  // Range noise reduced along each 2D scan: every return's range replaced by a local quadratic
  // fit of range against beam angle (in the lidar's x-y plane) over the returns of its scan
  // within `half_angle` (rad) whose ranges differ from its own by at most `max_jump` (m: the same
  // surface). Directions are kept. Returns must be in angle order within a scan.
  LidarLog smoothed_ranges(double half_angle, double max_jump) const;
  // The scans as calibrate's cost sees them: ranges smoothed over +-half_angle (rad, 0: off) on
  // the same surface (range steps up to kSameSurfaceJump), then every stride-th return kept.
  // *smoothed (when given): every return with its range smoothed, left empty with half_angle 0
  // (refine_on_planes' association, where its half angle is the same).
  LidarLog prepared(double half_angle, std::size_t stride, LidarLog* smoothed = nullptr) const;
};

constexpr double kSameSurfaceJump = 0.15;  // m, the largest range step within one surface

}  // namespace rqecal
