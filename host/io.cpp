#include "rqecal/io.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string_view>
#include <vector>

#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"

namespace rqecal {
namespace {

// A byte no text file of ours holds: control characters but tab, CR and LF, and non-ASCII.
bool is_binary(char c) {
  const auto u = static_cast<unsigned char>(c);
  return (u < 0x20 && c != '\t' && c != '\r' && c != '\n') || u >= 0x7f;
}

std::string hex_byte(unsigned value) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "%02x", value);
  return buf;
}

// The whole file, read in blocks; where one holds binary data the reading stops just past its
// first such byte, so that a device such as /dev/zero is not read until the memory is gone, and
// the lines before it still report their own errors first (LineReader::check_text reports it).
std::string read_file(const std::string& path, const char* what) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    throw Error(path + ": is a directory, not a " + what + " file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open " + what + " file (" + std::strerror(errno) + ")");
  std::string text;
  constexpr std::size_t kBlock = 1 << 20;
  std::vector<char> block(kBlock);
  while (in) {
    in.read(block.data(), static_cast<std::streamsize>(kBlock));
    const auto end = block.begin() + static_cast<std::ptrdiff_t>(in.gcount());
    const auto bad = std::find_if(block.begin(), end, is_binary);
    text.append(block.begin(), bad == end ? end : bad + 1);
    if (bad != end) return text;
  }
  if (in.bad()) throw Error(path + ": read error");
  return text;
}

// A field as messages quote it: at most 40 characters.
std::string printable(std::string_view s) {
  return s.size() > 40 ? std::string(s.substr(0, 40)) + "..." : std::string(s);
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
    // One '+' may lead (from_chars takes none); a sign after it is no number.
    if (!s.empty() && s.front() == '+') {
      s.remove_prefix(1);
      if (!s.empty() && (s.front() == '-' || s.front() == '+')) s = {};
    }
    double value = 0;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), value);
    if (ec == std::errc::result_out_of_range) {
      fail("field " + std::to_string(index + 1) + " (" + name + "): '" + printable(fields[index]) +
           "' is out of range");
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
           printable(fields[index]) + "'");
    }
    return value;
  }

  // Field `index` as a timestamp in seconds: finite, and not nanoseconds or microseconds since
  // the epoch (1e11 s is the year 5138).
  double stamp(const std::vector<std::string_view>& fields, std::size_t index) const {
    const double value = finite_number(fields, index, "timestamp");
    if (!(std::abs(value) <= 1e11)) {
      fail("field " + std::to_string(index + 1) + " (timestamp) " + printable(fields[index]) +
           " is beyond 1e11 s (nanoseconds or microseconds? expected seconds)");
    }
    return value;
  }

  // Fails unless `stamp` (field 1 of this line) is after the previous record's, as each file's
  // records (`record`: pose, scan) must be; then it is the previous one.
  void check_increasing(double stamp, const std::vector<std::string_view>& fields,
                        const char* record) {
    if (previous_line_ > 0 && !(stamp > previous_stamp_)) {
      fail("timestamp " + printable(fields[0]) + " is not after the previous " + record +
           "'s (line " + std::to_string(previous_line_) + "); " + record +
           " timestamps must increase");
    }
    previous_stamp_ = stamp;
    previous_line_ = line_;
  }

  const std::string& path() const { return path_; }
  int line() const { return line_; }
  bool empty() const { return text_.empty(); }
  // What "no poses / scans in file" adds where the lines end in CR alone (old Mac files).
  std::string line_end_hint() const {
    return text_.find('\r') != std::string::npos && text_.find('\n') == std::string::npos
               ? " (its lines end in CR alone; expected LF or CR LF)"
               : "";
  }

 private:
  void check_text(std::string_view line) const {
    for (const char c : line) {
      if (is_binary(c)) {
        fail("binary or non-ASCII data (byte 0x" + hex_byte(static_cast<unsigned char>(c)) +
             "); expected a text file");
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

  std::string path_;
  std::string text_;
  std::size_t pos_ = 0;
  int line_ = 0;
  double previous_stamp_ = 0;  // check_increasing's
  int previous_line_ = 0;
};

// Bounds far beyond any real log, so that garbage is refused at its line rather than found
// later in the world cloud without one.
constexpr double kFarthestPosition = 1e8;  // egomotion units
constexpr double kFarthestRange = 1e4;     // m

constexpr const char* kPoseFields[] = {"timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"};
constexpr const char* kScanFields[] = {"timestamp", "angle_min", "angle_increment", "range_min",
                                       "range_max"};

}  // namespace

Trajectory load_tum_poses(const std::string& path) {
  LineReader reader(path, "poses");
  std::vector<std::string_view> fields;
  std::vector<Pose> poses;
  while (reader.next(&fields)) {
    if (fields.size() != 8) {
      reader.fail("expected 8 fields (timestamp tx ty tz qx qy qz qw), found " +
                  std::to_string(fields.size()));
    }
    double v[8];
    v[0] = reader.stamp(fields, 0);
    for (int i = 1; i < 8; ++i) v[i] = reader.finite_number(fields, i, kPoseFields[i]);
    for (int i = 1; i <= 3; ++i) {
      if (std::abs(v[i]) > kFarthestPosition) {
        reader.fail("field " + std::to_string(i + 1) + " (" + kPoseFields[i] + ") " +
                    printable(fields[i]) +
                    " is beyond 1e8 from the origin (a position, in the "
                    "trajectory's own units)");
      }
    }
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
    reader.check_increasing(pose.stamp, fields, "pose");
    poses.push_back(pose);
  }
  if (poses.empty()) {
    throw Error(path + (reader.empty() ? ": empty poses file"
                                       : ": no poses in file" + reader.line_end_hint()));
  }
  return Trajectory(std::move(poses));
}

LidarLog load_scans(const std::string& path) {
  LineReader reader(path, "scans");
  std::vector<std::string_view> fields;
  LidarLog log;
  LaserScan scan;
  std::size_t scans = 0;
  // The last two scans' beams, angles and lines: a last scan with fewer beams at the same
  // angles than the one before is a file cut off in its last line.
  struct Shape {
    std::size_t beams = 0;
    double angle_min = 0, angle_increment = 0;
    int line = 0;
  } last, before_last;
  while (reader.next(&fields)) {
    if (fields.size() < 6) {
      reader.fail(
          "expected at least 6 fields (timestamp angle_min angle_increment range_min range_max "
          "r_0 ...), found " +
          std::to_string(fields.size()));
    }
    scan.stamp = reader.stamp(fields, 0);
    reader.check_increasing(scan.stamp, fields, "scan");
    scan.angle_min = reader.finite_number(fields, 1, kScanFields[1]);
    scan.angle_increment = reader.finite_number(fields, 2, kScanFields[2]);
    // Radians: a turn or more means degrees, or no scan at all.
    constexpr double kTurn = 2 * kPi * (1 + 1e-6);
    if (!(std::abs(scan.angle_min) <= kTurn)) {
      reader.fail("field 2 (angle_min) " + printable(fields[1]) +
                  " rad is more than a turn from 0 (degrees, not radians?)");
    }
    if (scan.angle_increment == 0) {
      reader.fail("field 3 (angle_increment) is 0: every beam would point the same way");
    }
    const std::size_t beams = fields.size() - 5;
    if (!(std::abs(scan.angle_increment) * static_cast<double>(beams - 1) <= kTurn)) {
      reader.fail(std::to_string(beams) + " beams " + printable(fields[2]) +
                  " rad apart span more than a turn (angle_increment in degrees, not radians?)");
    }
    scan.range_min = reader.finite_number(fields, 3, kScanFields[3]);
    scan.range_max = reader.number(fields, 4, kScanFields[4]);
    if (scan.range_min < 0) reader.fail("field 4 (range_min) is negative");
    if (std::isnan(scan.range_max)) reader.fail("field 5 (range_max) is not a number: nan");
    if (!(scan.range_max > scan.range_min)) {
      reader.fail("field 5 (range_max) is not above range_min");
    }
    scan.ranges.resize(fields.size() - 5);
    for (std::size_t i = 5; i < fields.size(); ++i) {
      const double range = reader.number(fields, i, "range");
      if (scan.is_return(range) && range > kFarthestRange) {
        reader.fail("field " + std::to_string(i + 1) + " (range) " + printable(fields[i]) +
                    " m is beyond 10 km: no lidar measures that far (millimetres, not metres?)");
      }
      scan.ranges[i - 5] = range;
    }
    log.add(scan);
    ++scans;
    before_last = last;
    last = {beams, scan.angle_min, scan.angle_increment, reader.line()};
  }
  if (scans == 0)
    throw Error(path + (reader.empty() ? ": empty scans file"
                                       : ": no scans in file" + reader.line_end_hint()));
  if (log.num_points() == 0) {
    throw Error(path +
                ": no valid range in any scan (every range is nan, inf, 0 or outside "
                "[range_min, range_max])");
  }
  if (scans >= 2 && last.beams < before_last.beams && last.angle_min == before_last.angle_min &&
      last.angle_increment == before_last.angle_increment) {
    throw Error(path + ":" + std::to_string(last.line) + ": the last scan has " +
                std::to_string(last.beams) + " beams where the one before (line " +
                std::to_string(before_last.line) + ") has " + std::to_string(before_last.beams) +
                " at the same angles: the file looks cut off (remove that line if it is not)");
  }
  return log;
}

namespace {

// A new file beside `target`, named target + suffix + pid.n for the first free n (never a file
// that was there before), open for writing; its name in *name. `path` (what the user named)
// goes in the message.
int create_beside(const std::string& path, const std::string& target, const char* suffix,
                  std::string* name) {
  int error = 0;
  for (int n = 0; n < 100; ++n) {
    *name = target + suffix + std::to_string(::getpid()) + "." + std::to_string(n);
    const int fd = ::open(name->c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd >= 0) return fd;
    error = errno;
    if (error != EEXIST) break;
  }
  throw Error(path + ": cannot write the output here (" + std::strerror(error) + ")");
}

// Error for `path` with what errno says, after the temporary file is closed and removed.
[[noreturn]] void fail_writing(const std::string& path, const char* what, int fd,
                               const std::string& tmp) {
  const int error = errno;
  if (fd >= 0) ::close(fd);
  ::unlink(tmp.c_str());
  throw Error(path + ": " + what + " (" + std::strerror(error) + ")");
}

}  // namespace

std::string output_target(const std::string& path) {
  namespace fs = std::filesystem;
  std::error_code ec;
  // Links followed one by one, so that one naming a file not yet there is written through too.
  fs::path target = path;
  for (int hops = 0; fs::is_symlink(fs::symlink_status(target, ec)); ++hops) {
    const fs::path next = fs::read_symlink(target, ec);
    if (ec || hops == 40) throw Error(path + ": is a symbolic link that leads nowhere (a loop?)");
    target = next.is_absolute() ? next : target.parent_path() / next;
  }
  const fs::file_status status = fs::status(target, ec);
  if (fs::is_directory(status)) {
    throw Error(path + ": is a directory; expected the name of a file to write");
  }
  if (fs::exists(status)) {
    if (!fs::is_regular_file(status)) {
      throw Error(path + ": is not a regular file (a device or a pipe?); expected a file to write");
    }
    if (::access(target.c_str(), W_OK) != 0) {
      throw Error(path + ": cannot be written (" + std::strerror(errno) + ")");
    }
  }
  return target.string();
}

void check_writable(const std::string& path) {
  std::string probe;
  ::close(create_beside(path, output_target(path), ".probe.", &probe));
  ::unlink(probe.c_str());
}

void write_text_file(const std::string& path, const std::string& text) {
  const std::string target = output_target(path);
  std::string tmp;
  const int fd = create_beside(path, target, ".tmp.", &tmp);
  // Written through the descriptor it was created with, and a file replaced keeps its
  // permissions (not set-uid or set-gid ones: the new file is this user's).
  struct stat replaced;
  if (::stat(target.c_str(), &replaced) == 0 && ::fchmod(fd, replaced.st_mode & 0777) != 0) {
    fail_writing(path, "cannot keep the replaced file's permissions", fd, tmp);
  }
  for (std::size_t done = 0; done < text.size();) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail_writing(path, "write failed", fd, tmp);
    done += static_cast<std::size_t>(n);
  }
  if (::close(fd) != 0) fail_writing(path, "write failed", -1, tmp);
  if (std::rename(tmp.c_str(), target.c_str()) != 0) {
    fail_writing(path, "cannot move the written file into place", -1, tmp);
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
