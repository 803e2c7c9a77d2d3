#include "rqecal/geometry.hpp"

#include <algorithm>
#include <array>
#include <cmath>

#include "rqecal/calibration.hpp"

namespace rqecal {

Eigen::Matrix3d rotation_from_rpy(double roll, double pitch, double yaw) {
  return (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

Eigen::Vector3d rpy_from_rotation(const Eigen::Matrix3d& R) {
  // R = Rz(yaw) Ry(pitch) Rx(roll): R(2,0) = -sin(pitch), R(2,1) / R(2,2) = tan(roll),
  // R(1,0) / R(0,0) = tan(yaw).
  const double pitch = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
  if (std::abs(R(2, 0)) > 1.0 - 1e-12) {  // gimbal lock: only roll -/+ yaw is defined
    const double yaw = 0;
    const double roll = std::atan2(-R(1, 2), R(1, 1));
    return {roll, pitch, yaw};
  }
  return {std::atan2(R(2, 1), R(2, 2)), pitch, std::atan2(R(1, 0), R(0, 0))};
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

Eigen::Matrix3d exp_so3(const Eigen::Vector3d& w) {
  const double angle = w.norm();
  if (angle < 1e-12) return Eigen::Matrix3d::Identity() + skew(w);
  return Eigen::AngleAxisd(angle, w / angle).toRotationMatrix();
}

Eigen::Vector3d log_so3(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

// ---- Calibration ----

namespace {
constexpr std::array<const char*, kNumParams> kParamNames = {
    "x", "y", "z", "roll", "pitch", "yaw", "scale", "time_offset"};
}

const char* param_name(int param) { return kParamNames.at(param); }

int param_index(const std::string& name) {
  for (int i = 0; i < kNumParams; ++i)
    if (name == kParamNames[i]) return i;
  return -1;
}

Eigen::Matrix3d Calibration::R_C_L() const { return rotation_from_rpy(roll, pitch, yaw); }

Eigen::Isometry3d Calibration::T_C_L() const {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R_C_L();
  T.translation() = t_C_L();
  return T;
}

std::array<double, kNumParams> Calibration::to_array() const {
  return {x, y, z, roll, pitch, yaw, scale, time_offset};
}

Calibration Calibration::from_array(const std::array<double, kNumParams>& v) {
  return {v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]};
}

}  // namespace rqecal
