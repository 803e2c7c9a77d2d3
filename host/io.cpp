#include "rqecal/io.hpp"

#include <unistd.h>

#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string_view>

#include "rqecal/error.hpp"

namespace rqecal {
namespace {

std::string read_file(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open " + what + " file");
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) throw Error(path + ": read error");
  return buffer.str();
}

// Walks the lines of a text file, keeping the 1-based line number for messages.
class LineReader {
 public:
  LineReader(std::string path, const char* what)
      : path_(std::move(path)), text_(read_file(path_, what)) {}

  // Next line that is neither blank nor a '#' comment, split into fields; false at the end.
  bool next(std::vector<std::string_view>* fields) {
    while (pos_ < text_.size()) {
      const std::size_t end = std::min(text_.find('\n', pos_), text_.size());
      std::string_view line(text_.data() + pos_, end - pos_);
      pos_ = end + 1;
      ++line_;
      check_text(line);
      split(line, fields);
      if (fields->empty() || fields->front().front() == '#') continue;
      return true;
    }
    return false;
  }

  [[noreturn]] void fail(const std::string& what) const {
    throw Error(path_ + ":" + std::to_string(line_) + ": " + what);
  }

  // Field `index` (0-based) as a number; nan and inf are accepted here, callers decide.
  double number(const std::vector<std::string_view>& fields, std::size_t index,
                const char* name) const {
    std::string_view s = fields[index];
    if (!s.empty() && s.front() == '+') s.remove_prefix(1);
    double value = 0;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), value);
    if (ec == std::errc::result_out_of_range) {
      fail("field " + std::to_string(index + 1) + " (" + name + "): '" +
           std::string(fields[index]) + "' is out of range");
    }
    if (ec != std::errc() || ptr != s.data() + s.size()) {
      fail("field " + std::to_string(index + 1) + " (" + name + "): '" + printable(fields[index]) +
           "' is not a number");
    }
    return value;
  }

  double finite_number(const std::vector<std::string_view>& fields, std::size_t index,
                       const char* name) const {
    const double value = number(fields, index, name);
    if (!std::isfinite(value)) {
      fail("field " + std::to_string(index + 1) + " (" + name + ") is not finite: '" +
           std::string(fields[index]) + "'");
    }
    return value;
  }

  const std::string& path() const { return path_; }
  int line() const { return line_; }
  bool empty() const { return text_.empty(); }

 private:
  void check_text(std::string_view line) const {
    for (const char c : line) {
      const auto u = static_cast<unsigned char>(c);
      if ((u < 0x20 && c != '\t' && c != '\r') || u >= 0x7f) {
        fail("binary or non-ASCII data (byte 0x" + hex(u) + "); expected a text file");
      }
    }
  }

  static void split(std::string_view line, std::vector<std::string_view>* fields) {
    fields->clear();
    std::size_t i = 0;
    while (i < line.size()) {
      while (i < line.size() &&
             (line[i] == ' ' || line[i] == '\t' || line[i] == '\r' || line[i] == ',')) {
        ++i;
      }
      const std::size_t start = i;
      while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r' &&
             line[i] != ',') {
        ++i;
      }
      if (i > start) fields->push_back(line.substr(start, i - start));
    }
  }

  static std::string hex(unsigned value) {
    char buf[8];
    std::snprintf(buf, sizeof buf, "%02x", value);
    return buf;
  }

  static std::string printable(std::string_view s) {
    return s.size() > 40 ? std::string(s.substr(0, 40)) + "..." : std::string(s);
  }

  std::string path_;
  std::string text_;
  std::size_t pos_ = 0;
  int line_ = 0;
};

constexpr const char* kPoseFields[] = {"timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"};
constexpr const char* kScanFields[] = {"timestamp", "angle_min", "angle_increment", "range_min",
                                       "range_max"};

}  // namespace

Trajectory load_tum_poses(const std::string& path) {
  LineReader reader(path, "poses");
  std::vector<std::string_view> fields;
  std::vector<Pose> poses;
  int previous_line = 0;
  while (reader.next(&fields)) {
    if (fields.size() != 8) {
      reader.fail("expected 8 fields (timestamp tx ty tz qx qy qz qw), found " +
                  std::to_string(fields.size()));
    }
    double v[8];
    for (int i = 0; i < 8; ++i) v[i] = reader.finite_number(fields, i, kPoseFields[i]);
    Pose pose;
    pose.stamp = v[0];
    pose.t_G_C = {v[1], v[2], v[3]};
    Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    const double norm = q.norm();
    if (norm < 1e-6) reader.fail("zero quaternion");
    if (std::abs(norm - 1) > 0.01) {
      reader.fail("quaternion norm " + std::to_string(norm) + " is far from 1");
    }
    pose.q_G_C = q.normalized();
    if (!poses.empty() && !(pose.stamp > poses.back().stamp)) {
      reader.fail("timestamp " + std::string(fields[0]) +
                  " is not after the previous pose's (line " + std::to_string(previous_line) +
                  "); pose timestamps must increase");
    }
    previous_line = reader.line();
    poses.push_back(pose);
  }
  if (poses.empty()) {
    throw Error(path + (reader.empty() ? ": empty poses file" : ": no poses in file"));
  }
  return Trajectory(std::move(poses));
}

LidarLog load_scans(const std::string& path) {
  LineReader reader(path, "scans");
  std::vector<std::string_view> fields;
  LidarLog log;
  LaserScan scan;
  std::size_t scans = 0;
  while (reader.next(&fields)) {
    if (fields.size() < 6) {
      reader.fail(
          "expected at least 6 fields (timestamp angle_min angle_increment range_min range_max "
          "r_0 ...), found " +
          std::to_string(fields.size()));
    }
    scan.stamp = reader.finite_number(fields, 0, kScanFields[0]);
    scan.angle_min = reader.finite_number(fields, 1, kScanFields[1]);
    scan.angle_increment = reader.finite_number(fields, 2, kScanFields[2]);
    scan.range_min = reader.finite_number(fields, 3, kScanFields[3]);
    scan.range_max = reader.number(fields, 4, kScanFields[4]);
    if (scan.range_min < 0) reader.fail("field 4 (range_min) is negative");
    if (!(scan.range_max > scan.range_min)) {
      reader.fail("field 5 (range_max) is not above range_min");
    }
    scan.ranges.resize(fields.size() - 5);
    for (std::size_t i = 5; i < fields.size(); ++i) {
      scan.ranges[i - 5] = reader.number(fields, i, "range");
    }
    log.add(scan);
    ++scans;
  }
  if (scans == 0)
    throw Error(path + (reader.empty() ? ": empty scans file" : ": no scans in file"));
  if (log.num_points() == 0) {
    throw Error(path +
                ": no valid range in any scan (every range is nan, inf or outside "
                "[range_min, range_max])");
  }
  return log;
}

void write_text_file(const std::string& path, const std::string& text) {
  const std::string tmp = path + ".tmp." + std::to_string(::getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw Error(path + ": cannot open for writing");
    out << text;
    out.flush();
    if (!out) {
      std::remove(tmp.c_str());
      throw Error(path + ": write failed");
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Error(path + ": cannot move the written file into place");
  }
}

void write_tum_poses(const std::string& path, const std::vector<Pose>& poses) {
  std::string text = "# timestamp tx ty tz qx qy qz qw\n";
  char buf[256];
  for (const Pose& p : poses) {
    const Eigen::Quaterniond& q = p.q_G_C;
    std::snprintf(buf, sizeof buf, "%.9f %.9g %.9g %.9g %.9g %.9g %.9g %.9g\n", p.stamp,
                  p.t_G_C.x(), p.t_G_C.y(), p.t_G_C.z(), q.x(), q.y(), q.z(), q.w());
    text += buf;
  }
  write_text_file(path, text);
}

void write_scans(const std::string& path, const std::vector<LaserScan>& scans) {
  std::string text = "# timestamp angle_min angle_increment range_min range_max ranges...\n";
  char buf[128];
  for (const LaserScan& s : scans) {
    std::snprintf(buf, sizeof buf, "%.9f %.12g %.12g %.9g %.9g", s.stamp, s.angle_min,
                  s.angle_increment, s.range_min, s.range_max);
    text += buf;
    for (const double r : s.ranges) {
      if (std::isfinite(r)) {
        std::snprintf(buf, sizeof buf, " %.4f", r);
      } else {
        std::snprintf(buf, sizeof buf, " %s", std::isnan(r) ? "nan" : "inf");
      }
      text += buf;
    }
    text += '\n';
  }
  write_text_file(path, text);
}

}  // namespace rqecal
