#pragma once
// Rotations and poses. Euler angles follow R = Rz(yaw) * Ry(pitch) * Rx(roll), in radians.
#include <Eigen/Core>
#include <Eigen/Geometry>

namespace rqecal {

using Matrix6d = Eigen::Matrix<double, 6, 6>;

Eigen::Matrix3d rotation_from_rpy(double roll, double pitch, double yaw);

// Inverse of rotation_from_rpy; pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi].
Eigen::Vector3d rpy_from_rotation(const Eigen::Matrix3d& R);

// [v]x, so that skew(a) * b == a.cross(b).
Eigen::Matrix3d skew(const Eigen::Vector3d& v);

// Exp map of so(3): rotation by |w| about w / |w|.
Eigen::Matrix3d exp_so3(const Eigen::Vector3d& w);
// Its inverse: the rotation vector of R, angle in [0, pi].
Eigen::Vector3d log_so3(const Eigen::Matrix3d& R);

constexpr double kPi = 3.14159265358979323846;
constexpr double deg2rad(double deg) { return deg * kPi / 180.0; }
constexpr double rad2deg(double rad) { return rad * 180.0 / kPi; }

}  // namespace rqecal
