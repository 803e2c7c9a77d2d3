#pragma once
// Readers and writers for the input formats. Every read failure throws rqecal::Error naming the
// file, the 1-based line and what is wrong.
//
// Poses: TUM trajectory text (as ORB-SLAM2/3 write it), one pose per line:
//   timestamp tx ty tz qx qy qz qw
//   Stamps strictly increasing; quaternions within 1 % of unit norm (then normalised).
// Scans: one scan per line, the fields of sensor_msgs/LaserScan, angles in radians:
//   timestamp angle_min angle_increment range_min range_max r_0 ... r_{n-1}
// In both, lines starting with '#' and blank lines are skipped.
#include <string>
#include <vector>

#include "rqecal/lidar.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

Trajectory load_tum_poses(const std::string& path);
LidarLog load_scans(const std::string& path);

// Writers; each writes a temporary file beside `path` and renames it, so that a failure leaves
// no half-written output.
void write_tum_poses(const std::string& path, const std::vector<Pose>& poses);
void write_scans(const std::string& path, const std::vector<LaserScan>& scans);
void write_text_file(const std::string& path, const std::string& text);
// Where write_text_file puts `path`: a symlink's target (the link is kept), else `path`. Throws
// rqecal::Error where that is a directory or an existing file that is not a regular one (a
// device, a pipe).
std::string output_target(const std::string& path);
// Throws rqecal::Error where write_text_file could not write `path` (output_target's checks,
// then a file created beside it under a fresh name and removed), so that a long run fails first.
void check_writable(const std::string& path);

}  // namespace rqecal
