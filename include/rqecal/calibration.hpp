#pragma once
// The calibration: the lidar's pose in the egomotion frame (T_C_L), the trajectory's scale and the
// clocks' offset. Parameter order everywhere: x, y, z, roll, pitch, yaw, scale, time_offset.
// Units inside the library: metres, radians, metres per egomotion unit, seconds. Files and flags
// use degrees for the angles; conversion happens at the edges (CLI, JSON).
#include <Eigen/Geometry>
#include <array>
#include <string>

namespace rqecal {

enum Param : int { kX = 0, kY, kZ, kRoll, kPitch, kYaw, kScale, kTimeOffset, kNumParams };

// "x", "y", "z", "roll", "pitch", "yaw", "scale", "time_offset".
const char* param_name(int param);
// Index of a parameter name, or -1.
int param_index(const std::string& name);

struct Calibration {
  double x = 0, y = 0, z = 0;           // t_C_L, metres
  double roll = 0, pitch = 0, yaw = 0;  // R_C_L = Rz(yaw) Ry(pitch) Rx(roll), radians
  double scale = 1;                     // metres per egomotion unit
  double time_offset = 0;               // a scan stamped tau uses the pose at tau + time_offset, s

  Eigen::Matrix3d R_C_L() const;
  Eigen::Vector3d t_C_L() const { return {x, y, z}; }
  Eigen::Isometry3d T_C_L() const;

  std::array<double, kNumParams> to_array() const;
  static Calibration from_array(const std::array<double, kNumParams>& values);
};

}  // namespace rqecal
