#include "rqecal/lidar.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "parallel.hpp"
#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"

namespace rqecal {

bool LaserScan::is_return(double range) const {
  return std::isfinite(range) && range > 0 && range >= range_min && range <= range_max;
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

namespace {

// d, a difference of two atan2 angles (within [-2 pi, 2 pi]), wrapped into [-pi, pi]: the bits
// of std::remainder(d, 2 pi), for which the subtraction is exact there, at a fraction of its
// cost.
double wrapped_angle_difference(double d) {
  if (d > kPi) return d - 2 * kPi;
  if (d < -kPi) return d + 2 * kPi;
  return d;
}

// smoothed_ranges for the returns of `scan` of `in`, written to `out`; `range` and `angle` are
// scratch.
void smooth_scan_ranges(const LidarLog& in, std::size_t scan, double half_angle, double max_jump,
                        std::vector<double>* range, std::vector<double>* angle, LidarLog* out) {
  const std::size_t begin = in.scan_begin[scan], end = in.scan_begin[scan + 1];
  const std::size_t n = end - begin;
  std::vector<double>& r = *range;
  std::vector<double>& a = *angle;
  r.resize(n);
  a.resize(n);
  for (std::size_t i = begin; i < end; ++i) {
    r[i - begin] = in.points_L[i].norm();
    a[i - begin] = std::atan2(in.points_L[i].y(), in.points_L[i].x());
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!(r[i] > 0)) continue;
    // Normal equations of r = c0 + c1 u + c2 u^2, u = angle - angle_i; returns stay in angle
    // order within a scan, so the window is a run of neighbours.
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    int used = 0;
    const auto add = [&](std::size_t j) {
      const double u = wrapped_angle_difference(a[j] - a[i]);
      if (!(std::abs(u) <= half_angle)) return false;
      if (std::abs(r[j] - r[i]) <= max_jump) {
        const Eigen::Vector3d f(1, u, u * u);
        A += f * f.transpose();
        b += f * r[j];
        ++used;
      }
      return true;
    };
    for (std::size_t j = i; j < n && add(j); ++j) {
    }
    for (std::size_t j = i; j-- > 0 && add(j);) {
    }
    if (used < 5) continue;  // too few to fit three terms and still average
    const Eigen::Vector3d c = A.ldlt().solve(b);
    if (std::isfinite(c[0]) && c[0] > 0) {
      out->points_L[begin + i] = in.points_L[begin + i] * (c[0] / r[i]);
    }
  }
}

}  // namespace

LidarLog LidarLog::smoothed_ranges(double half_angle, double max_jump) const {
  LidarLog out = *this;
  // Scans are independent: the two halves give one thread's bits.
  in_two_halves(num_scans(), num_points() >= kParallelPoints,
                [&](std::size_t first, std::size_t last) {
                  std::vector<double> range, angle;
                  for (std::size_t k = first; k < last; ++k) {
                    smooth_scan_ranges(*this, k, half_angle, max_jump, &range, &angle, &out);
                  }
                });
  return out;
}

LidarLog LidarLog::prepared(double half_angle, std::size_t stride, LidarLog* smoothed) const {
  if (half_angle <= 0) {
    if (smoothed) *smoothed = LidarLog{};
    return stride > 1 ? thinned(stride) : *this;
  }
  LidarLog all = smoothed_ranges(half_angle, kSameSurfaceJump);
  LidarLog out = stride > 1 ? all.thinned(stride) : all;
  if (smoothed) *smoothed = std::move(all);
  return out;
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
