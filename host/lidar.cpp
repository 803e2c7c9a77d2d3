#include "rqecal/lidar.hpp"

#include <cmath>

#include "rqecal/error.hpp"

namespace rqecal {

bool LaserScan::is_return(double range) const {
  return std::isfinite(range) && range >= range_min && range <= range_max;
}

void LidarLog::add(const LaserScan& scan) {
  stamps.push_back(scan.stamp);
  for (std::size_t i = 0; i < scan.ranges.size(); ++i) {
    const double r = scan.ranges[i];
    if (!scan.is_return(r)) continue;
    const double a = scan.angle_min + static_cast<double>(i) * scan.angle_increment;
    points_L.emplace_back(r * std::cos(a), r * std::sin(a), 0.0);
  }
  scan_begin.push_back(points_L.size());
}

void LidarLog::add(double stamp, const std::vector<Eigen::Vector3d>& points) {
  stamps.push_back(stamp);
  points_L.insert(points_L.end(), points.begin(), points.end());
  scan_begin.push_back(points_L.size());
}

LidarLog LidarLog::thinned(std::size_t stride) const {
  if (stride == 0) throw Error("thinning stride must be at least 1");
  LidarLog out;
  out.stamps = stamps;
  for (std::size_t k = 0; k < num_scans(); ++k) {
    for (std::size_t i = scan_begin[k]; i < scan_begin[k + 1]; i += stride) {
      out.points_L.push_back(points_L[i]);
    }
    out.scan_begin.push_back(out.points_L.size());
  }
  return out;
}

}  // namespace rqecal
