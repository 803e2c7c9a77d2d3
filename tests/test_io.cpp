// The loaders: good files parse, every kind of bad file fails with file:line and the reason.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/io.hpp"

using namespace rqecal;

namespace {

// A per-test prefix for temporary files: ctest runs the tests as parallel processes, and two
// tests writing one path raced (a reader saw the other's truncated file).
std::string test_prefix() {
  return std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()) + "_";
}

std::string write_temp(const std::string& name, const std::string& text) {
  const std::string path = ::testing::TempDir() + "/" + test_prefix() + "rqecal_io_" + name;
  std::ofstream(path, std::ios::binary) << text;
  return path;
}

// The loader's error message, or "" when it did not throw.
template <typename Load>
std::string error_of(Load load, const std::string& path) {
  try {
    load(path);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

std::string pose_error(const std::string& text) {
  return error_of(load_tum_poses, write_temp("poses.txt", text));
}
std::string scan_error(const std::string& text) {
  return error_of(load_scans, write_temp("scans.txt", text));
}

const char* kGoodPose = "0 0 0 0 0 0 0 1\n";

}  // namespace

TEST(Poses, ParsesTumWithCommentsAndNormalises) {
  const std::string path = write_temp("good_poses.txt",
                                      "# timestamp tx ty tz qx qy qz qw\n\n"
                                      "1.0 1 2 3 0 0 0 1\n"
                                      "1.5 4 5 6 0 0 0.7071068 0.7071068\r\n");
  const Trajectory t = load_tum_poses(path);
  ASSERT_EQ(t.poses().size(), 2u);
  EXPECT_EQ(t.poses()[1].t_G_C, Eigen::Vector3d(4, 5, 6));
  EXPECT_NEAR(t.poses()[1].q_G_C.norm(), 1, 1e-15);
  EXPECT_NEAR(t.poses()[1].q_G_C.z(), std::sqrt(0.5), 1e-7);
}

TEST(Poses, BadInputNamesFileLineAndProblem) {
  EXPECT_NE(error_of(load_tum_poses, "/nonexistent/poses.txt").find("cannot open"),
            std::string::npos);
  EXPECT_NE(pose_error("").find("empty poses file"), std::string::npos);
  EXPECT_NE(pose_error("# only a comment\n").find("no poses"), std::string::npos);
  EXPECT_NE(pose_error(std::string(kGoodPose) + "1 0 0 x 0 0 0 1\n")
                .find("poses.txt:2: field 4 (tz): 'x' is not a number"),
            std::string::npos);
  EXPECT_NE(pose_error("0 0 0 0 0 0 1\n").find(":1: expected 8 fields"), std::string::npos);
  EXPECT_NE(pose_error("0 0 0 0 0 0 0 1 5\n").find("found 9"), std::string::npos);
  EXPECT_NE(pose_error(std::string(kGoodPose) + "0 0 0 0 0 0 0 1\n").find(":2: timestamp"),
            std::string::npos);
  EXPECT_NE(pose_error(std::string(kGoodPose) + "-1 0 0 0 0 0 0 1\n").find("must increase"),
            std::string::npos);
  EXPECT_NE(pose_error("0 0 0 0 0 0 0 0\n").find(":1: zero quaternion"), std::string::npos);
  EXPECT_NE(pose_error("0 0 0 0 0 0 0 1.2\n").find("far from 1"), std::string::npos);
  EXPECT_NE(pose_error("nan 0 0 0 0 0 0 1\n").find("(timestamp) is not finite"), std::string::npos);
  EXPECT_NE(pose_error("inf 0 0 0 0 0 0 1\n").find("(timestamp) is not finite"), std::string::npos);
  EXPECT_NE(pose_error("0 0 0 0 0 0 0 1e999\n").find("out of range"), std::string::npos);
  EXPECT_NE(pose_error(std::string("\x89PNG\r\n\x1a\n\0\0\0", 11)).find("binary"),
            std::string::npos);
  EXPECT_NE(pose_error(std::string(kGoodPose) + std::string("1 0 0\0 0 0 0 0 1\n", 18))
                .find(":2: binary"),
            std::string::npos);
}

TEST(Scans, ParsesBeamsAndDropsNoReturns) {
  const std::string path =
      write_temp("good_scans.txt",
                 "# t amin ainc rmin rmax ranges\n"
                 "2.0 -1.5707963267948966 0.5235987755982988 0 10 1 nan 3 inf 0 11 -inf\n");
  const LidarLog log = load_scans(path);
  ASSERT_EQ(log.num_scans(), 1u);
  // Beams 0 (1 m at -90 deg) and 2 (3 m at -30 deg); a range of 0 is no return either.
  ASSERT_EQ(log.num_points(), 2u);
  EXPECT_NEAR((log.points_L[0] - Eigen::Vector3d(0, -1, 0)).norm(), 0, 1e-15);
  EXPECT_NEAR((log.points_L[1] - Eigen::Vector3d(3 * std::sqrt(0.75), -1.5, 0)).norm(), 0, 1e-14);
  EXPECT_EQ(log.scan_begin, (std::vector<std::size_t>{0, 2}));
}

TEST(Scans, BadInputNamesFileLineAndProblem) {
  const std::string good = "0 0 0.01 0.1 30 1 2 3\n";
  EXPECT_NE(error_of(load_scans, "/nonexistent/scans.txt").find("cannot open scans"),
            std::string::npos);
  EXPECT_NE(scan_error("").find("empty scans file"), std::string::npos);
  EXPECT_NE(scan_error(good + "1 0 0.01 0.1 30 1 two 3\n")
                .find("scans.txt:2: field 7 (range): 'two' is not a number"),
            std::string::npos);
  EXPECT_NE(scan_error("1 0 0.01 0.1 30\n").find(":1: expected at least 6 fields"),
            std::string::npos);
  EXPECT_NE(scan_error("nan 0 0.01 0.1 30 1\n").find("(timestamp) is not finite"),
            std::string::npos);
  EXPECT_NE(scan_error("0 0 0.01 0.1 30 nan inf 50\n1 0 0.01 0.1 30 0.01\n")
                .find("no valid range in any scan"),
            std::string::npos);
  EXPECT_NE(scan_error("0 0 0.01 5 1 1\n").find("(range_max) is not above range_min"),
            std::string::npos);
  EXPECT_NE(scan_error(std::string("\xff\xd8\xff\xe0 garbage\n")).find(":1: binary"),
            std::string::npos);
}

TEST(Scans, RefuseWhatNoLidarRecords) {
  const std::string good = "0 0 0.01 0.1 30 1 2 3\n";
  // Scans out of order or twice, as poses are refused.
  EXPECT_NE(scan_error(good + "1 0 0.01 0.1 30 1\n" + good)
                .find("scans.txt:3: timestamp 0 is not after the previous scan's (line 2)"),
            std::string::npos);
  EXPECT_NE(scan_error(good + good).find(":2: timestamp"), std::string::npos);
  // Beams that all point one way, span more than a turn, or start more than a turn out.
  EXPECT_NE(scan_error("0 0 0 0.1 30 1 2 3\n").find(":1: field 3 (angle_increment) is 0"),
            std::string::npos);
  EXPECT_NE(scan_error("0 -2 0.5 0.1 30 1 2 3 4 5 6 7 8 9 10 11 12 13 14\n")
                .find(":1: 14 beams 0.5 rad apart span more than a turn"),
            std::string::npos);
  EXPECT_EQ(scan_error("0 3 -0.5 0.1 30 1 2 3 4 5 6 7 8 9 10 11 12 13\n"), "");  // 6 rad, clockwise
  EXPECT_NE(scan_error("0 -135 0.25 0.1 30 1 2 3\n").find("(angle_min) -135 rad is more than"),
            std::string::npos);
  // Every range 0 (no return) with range_min 0.
  EXPECT_NE(scan_error("0 0 0.01 0 30 0 0 0\n").find("no valid range"), std::string::npos);
  // A return beyond 10 km, and positions beyond 1e8: refused at their line, not later in the
  // cloud. A range beyond range_max is no return, however large.
  EXPECT_NE(scan_error(good + "1 0 0.01 0.1 1e12 1 2e4 3\n")
                .find("scans.txt:2: field 7 (range) 2e4 m is beyond 10 km"),
            std::string::npos);
  EXPECT_EQ(scan_error("0 0 0.01 0.1 1e4 1 1e4 1e9\n"), "");
  EXPECT_NE(pose_error(std::string(kGoodPose) + "1 0 -2e8 0 0 0 0 1\n")
                .find("poses.txt:2: field 3 (ty) -2e8 is beyond 1e8 from the origin"),
            std::string::npos);
  EXPECT_EQ(pose_error("0 6e6 -5.2e6 1e8 0 0 0 1\n"), "");  // ECEF-like
}

TEST(Inputs, SignsDirectoriesAndLongFieldsGetClearErrors) {
  EXPECT_NE(pose_error("0 +-1 0 0 0 0 0 1\n").find(":1: field 2 (tx): '+-1' is not a number"),
            std::string::npos);
  EXPECT_EQ(pose_error("0 +1 0 0 0 0 0 1\n"), "");
  EXPECT_NE(pose_error("# t tx ty tz qx qy qz qw\r0 0 0 0 0 0 0 1\r").find("CR alone"),
            std::string::npos);
  const std::string dir = ::testing::TempDir();
  EXPECT_NE(error_of(load_tum_poses, dir).find(": is a directory, not a poses file"),
            std::string::npos);
  EXPECT_NE(error_of(load_scans, dir).find(": is a directory, not a scans file"),
            std::string::npos);
  // Stamps in nanoseconds since the epoch are refused, seconds since it are taken.
  EXPECT_NE(pose_error("1734567890123456789 0 0 0 0 0 0 1\n").find("beyond 1e11 s (nanoseconds"),
            std::string::npos);
  EXPECT_EQ(pose_error("1734567890.123456 0 0 0 0 0 0 1\n"), "");
  EXPECT_NE(scan_error("1734567890123456789 0 0.01 0.1 30 1\n").find(":1: field 1 (timestamp)"),
            std::string::npos);
  // A device that never ends is refused at its first block, not read until the memory is gone.
  EXPECT_NE(error_of(load_tum_poses, "/dev/zero").find("/dev/zero:1: binary"), std::string::npos);
  // Binary data later in a file does not hide the first error.
  EXPECT_NE(pose_error(std::string(kGoodPose) + "1 0 0 q 0 0 0 1\n" +
                       std::string("2 0 0\0 0 0 0 1\n", 16))
                .find(":2: field 4 (tz): 'q' is not a number"),
            std::string::npos);
  // A 5000-digit number is quoted by its first 40 characters.
  const std::string error = pose_error("0 1" + std::string(5000, '0') + " 0 0 0 0 0 1\n");
  EXPECT_NE(error.find("' is out of range"), std::string::npos);
  EXPECT_LT(error.size(), 200u);
}

TEST(Scans, ThinnedKeepsEveryKthReturnOfEachScan) {
  LidarLog log;
  std::vector<Eigen::Vector3d> a, b;
  for (int i = 0; i < 7; ++i) a.emplace_back(i, 0, 0);
  for (int i = 0; i < 3; ++i) b.emplace_back(0, i, 0);
  log.add(1.0, a);
  log.add(2.0, b);
  const LidarLog t = log.thinned(3);
  ASSERT_EQ(t.num_scans(), 2u);
  EXPECT_EQ(t.stamps, log.stamps);
  EXPECT_EQ(t.scan_begin, (std::vector<std::size_t>{0, 3, 4}));
  EXPECT_EQ(t.points_L[2], Eigen::Vector3d(6, 0, 0));
  EXPECT_EQ(t.points_L[3], Eigen::Vector3d(0, 0, 0));
  EXPECT_EQ(log.thinned(1).points_L, log.points_L);
  EXPECT_THROW(log.thinned(0), Error);
}

// A wall at x = 4 m seen from the origin, one return per 0.25 degrees, 5 cm range noise, and a
// step to a wall at 8 m half-way: the smoothing cuts the noise on each wall and keeps the step.
TEST(Scans, SmoothedRangesCutNoiseAndKeepSteps) {
  std::mt19937 rng(4);
  std::normal_distribution<double> noise(0, 0.05);
  LidarLog log;
  std::vector<Eigen::Vector3d> scan, truth;
  for (int i = -120; i <= 120; ++i) {
    const double a = deg2rad(0.25 * i);
    const double r = (i < 0 ? 4.0 : 8.0) / std::cos(a);
    const Eigen::Vector3d dir(std::cos(a), std::sin(a), 0);
    truth.push_back(r * dir);
    scan.push_back((r + noise(rng)) * dir);
  }
  log.add(0.0, scan);
  const LidarLog smooth = log.smoothed_ranges(deg2rad(4), 0.15);
  ASSERT_EQ(smooth.num_points(), log.num_points());
  double before = 0, after = 0, worst = 0;
  for (std::size_t i = 0; i < truth.size(); ++i) {
    before += (log.points_L[i] - truth[i]).squaredNorm();
    after += (smooth.points_L[i] - truth[i]).squaredNorm();
    worst = std::max(worst, (smooth.points_L[i] - truth[i]).norm());
    // Directions are kept: only the range changes.
    EXPECT_NEAR(smooth.points_L[i].normalized().dot(log.points_L[i].normalized()), 1.0, 1e-12);
  }
  EXPECT_LT(after, 0.25 * before);  // noise std at least halved
  EXPECT_LT(worst, 0.15);           // no return dragged across the step
  EXPECT_EQ(log.smoothed_ranges(0, 0.15).points_L, log.points_L);
}

TEST(Scans, SmoothedRangesOfALargeLogAreEachScansOwn) {
  // Large enough to be smoothed on two threads; each scan alone is smoothed on one.
  std::mt19937 rng(9);
  std::normal_distribution<double> noise(0, 0.05);
  LidarLog log;
  for (int k = 0; k < 300; ++k) {
    std::vector<Eigen::Vector3d> scan;
    for (int i = -120; i <= 120; ++i) {
      const double a = deg2rad(0.25 * i + 0.01 * k);
      const double r = (i < 10 * (k % 7) ? 4.0 : 8.0) / std::cos(a) + noise(rng);
      scan.emplace_back(r * std::cos(a), r * std::sin(a), 0);
    }
    log.add(0.025 * k, scan);
  }
  ASSERT_GE(log.num_points(), 50000u);
  const LidarLog smooth = log.smoothed_ranges(deg2rad(4), 0.15);
  for (std::size_t k = 0; k < log.num_scans(); ++k) {
    LidarLog one;
    one.add(log.stamps[k],
            std::vector<Eigen::Vector3d>(
                log.points_L.begin() + static_cast<std::ptrdiff_t>(log.scan_begin[k]),
                log.points_L.begin() + static_cast<std::ptrdiff_t>(log.scan_begin[k + 1])));
    const LidarLog alone = one.smoothed_ranges(deg2rad(4), 0.15);
    for (std::size_t i = 0; i < alone.num_points(); ++i) {
      ASSERT_EQ(alone.points_L[i], smooth.points_L[log.scan_begin[k] + i]) << k << " " << i;
    }
  }
}

TEST(Writers, RoundTripAndLeaveNoTemporaryFile) {
  std::vector<Pose> poses(2);
  poses[1].stamp = 0.005;
  poses[1].t_G_C = {1.25, -2.5, 3.125};
  const std::string pose_path = ::testing::TempDir() + "/rqecal_roundtrip_poses.txt";
  write_tum_poses(pose_path, poses);
  const Trajectory t = load_tum_poses(pose_path);
  EXPECT_EQ(t.poses()[1].t_G_C, poses[1].t_G_C);
  LaserScan scan;
  scan.stamp = 1;
  scan.angle_increment = 0.1;
  scan.range_min = 0.1;
  scan.range_max = 30;
  scan.ranges = {1.5, std::nan(""), INFINITY, 2.25};
  const std::string scan_path = ::testing::TempDir() + "/rqecal_roundtrip_scans.txt";
  write_scans(scan_path, {scan});
  EXPECT_EQ(load_scans(scan_path).num_points(), 2u);
  EXPECT_THROW(write_text_file("/nonexistent/dir/out.json", "{}"), Error);
}

TEST(Writers, WriteThroughLinksAndRefuseWhatIsNoFile) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(::testing::TempDir()) / "rqecal_writers";
  fs::remove_all(dir);
  fs::create_directories(dir);
  // A link to the file is kept, and the file it names is written.
  const fs::path target = dir / "target.json", link = dir / "link.json";
  std::ofstream(target) << "old";
  fs::create_symlink(target, link);
  write_text_file(link.string(), "new");
  EXPECT_TRUE(fs::is_symlink(link));
  std::ifstream in(target);
  std::string text;
  in >> text;
  EXPECT_EQ(text, "new");
  // A directory, or a device, is never replaced by a file.
  EXPECT_THROW(write_text_file(dir.string(), "{}"), Error);
  EXPECT_THROW(check_writable(dir.string()), Error);
  EXPECT_THROW(check_writable("/dev/null"), Error);
  EXPECT_TRUE(fs::is_character_file("/dev/null"));
  // A link to a file not yet there is written through, a loop refused; a file replaced keeps its
  // permissions (0604: no umask gives new files those).
  const fs::path dangling = dir / "dangling.json", loop = dir / "loop.json";
  fs::create_symlink("made_by_link.json", dangling);
  write_text_file(dangling.string(), "made");
  EXPECT_TRUE(fs::is_symlink(dangling));
  EXPECT_TRUE(fs::is_regular_file(dir / "made_by_link.json"));
  fs::create_symlink("loop.json", loop);
  EXPECT_THROW(write_text_file(loop.string(), "{}"), Error);
  EXPECT_TRUE(fs::is_symlink(loop));
  const fs::perms mode = fs::perms::owner_read | fs::perms::owner_write | fs::perms::others_read;
  fs::permissions(target, mode);
  write_text_file(target.string(), "again");
  EXPECT_EQ(fs::status(target).permissions(), mode);
  fs::remove(dangling);
  fs::remove(loop);
  fs::remove(dir / "made_by_link.json");
  // The probe is a fresh name: a user's file named like it survives.
  const fs::path out = dir / "out.json";
  std::ofstream(out.string() + ".probe") << "keep";
  check_writable(out.string());
  EXPECT_TRUE(fs::exists(out.string() + ".probe"));
  EXPECT_FALSE(fs::exists(out));
  std::size_t files = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    files += entry.is_regular_file() && !entry.is_symlink();
  }
  EXPECT_EQ(files, 2u);  // target.json and out.json.probe: no temporary left
  fs::remove_all(dir);
}
