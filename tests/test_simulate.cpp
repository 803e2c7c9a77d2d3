#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <iterator>
#include <string>
#include <vector>

#include "rqecal/error.hpp"
#include "rqecal/simulate.hpp"

namespace rqecal {
namespace {

SimOptions noise_free(const std::string& env) {
  SimOptions o;
  o.env = env;
  o.range_noise = 0;
  o.pose_noise_pos = 0;
  o.pose_noise_rot = 0;
  return o;
}

// No motion, no noise, lidar frame = platform frame: the lidar sits still at the world's centre.
SimOptions still(const std::string& env) {
  SimOptions o = noise_free(env);
  o.motion_translation = 0;
  o.motion_rotation = 0;
  o.truth = Calibration{};
  o.duration = 0.1;
  return o;
}

int beam_at(const LaserScan& scan, double angle) {
  return static_cast<int>(std::lround((angle - scan.angle_min) / scan.angle_increment));
}

// As LidarLog::add computes it.
double angle_of(const LaserScan& scan, int beam) {
  return scan.angle_min + static_cast<double>(beam) * scan.angle_increment;
}

// ---- Options ----

TEST(SimOptions, DefaultsAreValid) {
  std::string why;
  EXPECT_TRUE(SimOptions().IsValid(&why)) << why;
  for (const std::string& env : sim_environments()) {
    SimOptions o;
    o.env = env;
    EXPECT_TRUE(o.IsValid(&why)) << env << ": " << why;
  }
}

TEST(SimOptions, EnvironmentsInOrder) {
  EXPECT_EQ(sim_environments(),
            (std::vector<std::string>{"room", "parking", "plane_city", "forest", "triangles"}));
}

void expect_invalid(const SimOptions& o, const std::string& field) {
  std::string why;
  EXPECT_FALSE(o.IsValid(&why)) << field;
  EXPECT_NE(why.find(field), std::string::npos) << "'" << why << "' does not name " << field;
  try {
    simulate(o);
    ADD_FAILURE() << "simulate() accepted a bad " << field;
  } catch (const Error& e) {
    EXPECT_EQ(std::string(e.what()).rfind("invalid simulation options: ", 0), 0u) << e.what();
    EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
  }
}

TEST(SimOptions, RejectsBadFieldsByName) {
  SimOptions o;
  o.duration = -1;
  expect_invalid(o, "duration");
  o = SimOptions();
  o.lidar_rate = 0;
  expect_invalid(o, "lidar_rate");
  o = SimOptions();
  o.pose_rate = 0;
  expect_invalid(o, "pose_rate");
  o = SimOptions();
  o.field_of_view = 0;
  expect_invalid(o, "field_of_view");
  o.field_of_view = -1;
  expect_invalid(o, "field_of_view");
  o = SimOptions();
  o.env = "moon";
  expect_invalid(o, "env");
  o = SimOptions();
  o.beam_step = 0;
  expect_invalid(o, "beam_step");
  o = SimOptions();
  o.range_noise = -0.1;
  expect_invalid(o, "range_noise");
  o = SimOptions();
  o.truth.scale = 0;
  expect_invalid(o, "truth.scale");
  o = SimOptions();
  o.motion_translation = 5;  // through the room's walls
  expect_invalid(o, "motion_translation");
  o = SimOptions();
  o.init_scale = 1;
  expect_invalid(o, "init_scale");
  o = SimOptions();
  o.pose_noise_highpass = -1;
  expect_invalid(o, "pose_noise_highpass");
}

// ---- Counts, fields and clocks ----

TEST(Simulate, DefaultScanLayout) {
  SimOptions o = noise_free("room");
  o.duration = 10;
  o.truth.time_offset = 0.02;
  const SimLog log = simulate(o);
  ASSERT_EQ(log.scans.size(), 401u);  // k = 0 .. 400 at 40 Hz
  for (std::size_t k = 0; k < log.scans.size(); ++k) {
    const LaserScan& s = log.scans[k];
    ASSERT_EQ(s.ranges.size(), 961u);  // 240 deg in 0.25 deg steps, both ends included
    EXPECT_DOUBLE_EQ(s.stamp, static_cast<double>(k) / 40 - 0.02);
    EXPECT_DOUBLE_EQ(s.angle_min, -deg2rad(120));
    EXPECT_DOUBLE_EQ(s.angle_increment, deg2rad(0.25));
    EXPECT_EQ(s.range_min, o.range_min);
    EXPECT_EQ(s.range_max, o.range_max);
  }
  EXPECT_DOUBLE_EQ(angle_of(log.scans[0], 960), deg2rad(120));
  EXPECT_EQ(log.truth.time_offset, 0.02);
}

TEST(Simulate, PosesCoverEveryScanWhateverTheOffset) {
  for (double offset : {-1.0, 0.0, 1.0}) {
    SimOptions o;
    o.duration = 2;
    o.pose_rate = 100;
    o.truth.time_offset = offset;
    const SimLog log = simulate(o);
    const Trajectory trajectory = log.trajectory();
    const double extra = std::max(0.5, std::abs(offset) + 0.2);
    EXPECT_LE(trajectory.begin_time(), -extra + 1e-12) << offset;
    EXPECT_GE(trajectory.end_time(), o.duration + extra - 1e-12) << offset;
    for (std::size_t j = 1; j < log.poses.size(); ++j) {
      EXPECT_NEAR(log.poses[j].stamp - log.poses[j - 1].stamp, 0.01, 1e-12);
      EXPECT_NEAR(log.poses[j].q_G_C.norm(), 1, 1e-12);
      EXPECT_GT(log.poses[j].q_G_C.dot(log.poses[j - 1].q_G_C), 0);  // no sign flips
    }
    for (const LaserScan& s : log.scans) {
      Eigen::Quaterniond q;
      Eigen::Vector3d t;
      EXPECT_TRUE(trajectory.interpolate(s.stamp + offset, &q, &t)) << s.stamp;
    }
  }
}

TEST(Simulate, LidarLogHoldsTheReturns) {
  SimOptions o;
  o.env = "forest";
  o.duration = 1;
  const SimLog log = simulate(o);
  const LidarLog lidar = log.lidar_log();
  ASSERT_EQ(lidar.num_scans(), log.scans.size());
  std::size_t returns = 0;
  for (std::size_t k = 0; k < log.scans.size(); ++k) {
    EXPECT_EQ(lidar.stamps[k], log.scans[k].stamp);
    for (double r : log.scans[k].ranges) returns += log.scans[k].is_return(r) ? 1 : 0;
  }
  EXPECT_EQ(lidar.num_points(), returns);
  EXPECT_GT(returns, 0u);
}

// ---- Determinism ----

TEST(Simulate, SameSeedSameLogOtherSeedOtherLog) {
  SimOptions o;
  o.duration = 2;
  const SimLog a = simulate(o);
  const SimLog b = simulate(o);
  ASSERT_EQ(a.poses.size(), b.poses.size());
  for (std::size_t j = 0; j < a.poses.size(); ++j) {
    EXPECT_EQ(a.poses[j].stamp, b.poses[j].stamp);
    EXPECT_EQ(a.poses[j].q_G_C.coeffs(), b.poses[j].q_G_C.coeffs());
    EXPECT_EQ(a.poses[j].t_G_C, b.poses[j].t_G_C);
  }
  ASSERT_EQ(a.scans.size(), b.scans.size());
  for (std::size_t k = 0; k < a.scans.size(); ++k) EXPECT_EQ(a.scans[k].ranges, b.scans[k].ranges);
  EXPECT_EQ(a.initial.to_array(), b.initial.to_array());

  o.seed = 2;
  const SimLog c = simulate(o);
  ASSERT_EQ(c.poses.size(), a.poses.size());
  bool poses_differ = false, ranges_differ = false;
  for (std::size_t j = 0; j < a.poses.size(); ++j) {
    poses_differ = poses_differ || a.poses[j].t_G_C != c.poses[j].t_G_C;
  }
  for (std::size_t k = 0; k < a.scans.size(); ++k) {
    ranges_differ = ranges_differ || a.scans[k].ranges != c.scans[k].ranges;
  }
  EXPECT_TRUE(poses_differ);
  EXPECT_TRUE(ranges_differ);
}

// The noise seed draws new noise on the same trajectory: without noise its logs are the seed's,
// bit for bit; with noise the poses and ranges differ by noise alone, and the guess stays.
TEST(Simulate, NoiseSeedKeepsTheTrajectory) {
  SimOptions o;
  o.duration = 2;
  const SimLog own = simulate(o);
  o.noise_seed = o.seed;
  const SimLog same = simulate(o);
  o.noise_seed = 7;
  const SimLog other = simulate(o);
  ASSERT_EQ(other.poses.size(), own.poses.size());
  double largest_step = 0;
  for (std::size_t j = 0; j < own.poses.size(); ++j) {
    EXPECT_EQ(same.poses[j].t_G_C, own.poses[j].t_G_C);
    largest_step = std::max(largest_step, (other.poses[j].t_G_C - own.poses[j].t_G_C).norm());
  }
  EXPECT_GT(largest_step, 0.05);  // two 5 cm draws per axis
  EXPECT_LT(largest_step, 0.6);   // 10 sigma of their difference, not another trajectory
  EXPECT_EQ(other.initial.to_array(), own.initial.to_array());

  o.pose_noise_pos = o.pose_noise_rot = o.range_noise = 0;
  o.noise_seed = 0;
  const SimLog clean = simulate(o);
  o.noise_seed = 7;
  const SimLog clean_other = simulate(o);
  for (std::size_t j = 0; j < clean.poses.size(); ++j) {
    EXPECT_EQ(clean_other.poses[j].t_G_C, clean.poses[j].t_G_C);
    EXPECT_EQ(clean_other.poses[j].q_G_C.coeffs(), clean.poses[j].q_G_C.coeffs());
  }
  for (std::size_t k = 0; k < clean.scans.size(); ++k) {
    EXPECT_EQ(clean_other.scans[k].ranges, clean.scans[k].ranges);
  }
}

// ---- Ranges computed by hand ----
// The room is the interior of [-5, 5] x [-4, 4] x [0, 3] with furniture near the walls (bookshelf,
// desk, cabinet, sofa, pillar: kRoomBoxes below); the platform's centre is (0, 0, 1.2).

TEST(SimulateRoom, RangesFromTheCentre) {
  const SimLog log = simulate(still("room"));
  EXPECT_EQ(log.poses.front().t_G_C, Eigen::Vector3d(0, 0, 1.2));
  const LaserScan& s = log.scans.at(0);
  EXPECT_NEAR(s.ranges[beam_at(s, 0)], 5.0, 1e-9);         // wall x = 5
  EXPECT_NEAR(s.ranges[beam_at(s, kPi / 2)], 4.0, 1e-9);   // wall y = 4
  EXPECT_NEAR(s.ranges[beam_at(s, -kPi / 2)], 4.0, 1e-9);  // wall y = -4
  // At 45 deg the beam meets y = 4 at x = 4, before x = 5, short of the cabinet (x >= 4.4).
  const int i45 = beam_at(s, kPi / 4);
  EXPECT_NEAR(s.ranges[i45], 4.0 / std::sin(angle_of(s, i45)), 1e-9);
  // The first beam, at -120 deg, meets y = -4 at x = -2.31, clear of the pillar and the desk.
  EXPECT_NEAR(s.ranges[0], 4.0 / -std::sin(angle_of(s, 0)), 1e-9);
  // A closed room: every beam returns.
  for (double r : s.ranges) EXPECT_TRUE(s.is_return(r));
}

TEST(SimulateRoom, LeverArmTurnAndClock) {
  SimOptions o = still("room");
  o.truth.x = 0.5;
  o.truth.yaw = kPi / 2;  // the lidar at (0.5, 0, 1.2) looking along +y
  o.truth.scale = 2;
  o.truth.time_offset = 0.3;
  const SimLog log = simulate(o);
  const LaserScan& s = log.scans.at(0);
  EXPECT_DOUBLE_EQ(s.stamp, -0.3);
  EXPECT_NEAR(s.ranges[beam_at(s, 0)], 4.0, 1e-9);                 // +y: wall y = 4
  EXPECT_NEAR(s.ranges[beam_at(s, -kPi / 2)], 4.5, 1e-9);          // +x: wall x = 5
  EXPECT_NEAR(s.ranges[beam_at(s, kPi / 2)], 5.5, 1e-9);           // -x: wall x = -5
  EXPECT_EQ(log.poses.front().t_G_C, Eigen::Vector3d(0, 0, 0.6));  // egomotion units
}

TEST(SimulateRoom, PillarFromOutsideAndFloor) {
  SimOptions o = still("room");
  o.truth.yaw = kPi;  // beam a runs along (-cos a, -sin a) in G
  SimLog log = simulate(o);
  const LaserScan& s = log.scans.at(0);
  // The pillar's face x = -3.6 spans y in [-2, -1.6].
  const int i = beam_at(s, deg2rad(26.5));
  const double a = angle_of(s, i);
  const double y = -3.6 * std::tan(a);
  ASSERT_TRUE(y > -2 && y < -1.6) << y;
  EXPECT_NEAR(s.ranges[i], 3.6 / std::cos(a), 1e-9);

  o.truth = Calibration{};
  o.truth.roll = deg2rad(30);  // the -y beam points 30 deg down
  log = simulate(o);
  const LaserScan& t = log.scans.at(0);
  EXPECT_NEAR(t.ranges[beam_at(t, -kPi / 2)], 1.2 / std::sin(deg2rad(30)), 1e-9);
}

// The forest has three landmarks: a trunk of radius 0.3 at (5, 0), a boulder of radius 1 centred
// at (0, -6, 0.6) and a stump of radius 0.5 and height 1 at (0, 5); the lidar sits at z = 1.2.
TEST(SimulateForest, CylinderSphereCapAndGround) {
  SimOptions o = still("forest");
  SimLog log = simulate(o);
  const LaserScan& s = log.scans.at(0);
  EXPECT_NEAR(s.ranges[beam_at(s, 0)], 4.7, 1e-9);  // trunk side
  // Boulder: the beam passes 0.6 above the centre, so it enters at y = -6 + sqrt(1 - 0.36).
  EXPECT_NEAR(s.ranges[beam_at(s, -kPi / 2)], 5.2, 1e-9);

  // Tilted down onto the middle of the stump's cap (y = 5, z = 1).
  o.truth.roll = -std::atan2(0.2, 5.0);
  log = simulate(o);
  const LaserScan& cap = log.scans.at(0);
  EXPECT_NEAR(cap.ranges[beam_at(cap, kPi / 2)], std::hypot(5.0, 0.2), 1e-9);

  // Steeper, onto the ground at y = 2.08.
  o.truth.roll = deg2rad(-30);
  log = simulate(o);
  const LaserScan& ground = log.scans.at(0);
  EXPECT_NEAR(ground.ranges[beam_at(ground, kPi / 2)], 2.4, 1e-9);
}

// The triangle array has two landmark prisms: one with its face x = 5 across +x, one whose face
// from (-1, 5) to (1, 6) crosses +y at y = 5.5.
TEST(SimulateTriangles, PrismFaces) {
  const SimLog log = simulate(still("triangles"));
  const LaserScan& s = log.scans.at(0);
  EXPECT_NEAR(s.ranges[beam_at(s, 0)], 5.0, 1e-9);
  const int i = beam_at(s, kPi / 2);
  // The slanted face is y = 5.5 + x / 2; the beam's x-component is cos(a) ~ 1e-16.
  const double a = angle_of(s, i);
  EXPECT_NEAR(s.ranges[i], 5.5 / (std::sin(a) - 0.5 * std::cos(a)), 1e-9);
}

// ---- Consistency with the true chain ----

struct Box {
  Eigen::Vector3d lo, hi;
};

// The room as the simulator builds it, written out again here so that the check does not use the
// simulator's ray casting.
const Box kRoomBoxes[] = {
    {{-5, -4, 0}, {5, 4, 3}},          // walls, floor, ceiling
    {{-3, 3.4, 0}, {-1, 4, 2}},        // bookshelf
    {{1.5, -4, 0}, {3.5, -3.2, 0.8}},  // desk
    {{4.4, 0.5, 0}, {5, 2, 1.5}},      // cabinet
    {{-5, 0.5, 0}, {-4.2, 2.5, 0.6}},  // sofa
    {{-4, -2, 0}, {-3.6, -1.6, 3}},    // pillar
};

bool on_surface(const Box& b, const Eigen::Vector3d& p, double tol) {
  for (int a = 0; a < 3; ++a) {
    if (p[a] < b.lo[a] - tol || p[a] > b.hi[a] + tol) return false;
  }
  for (int a = 0; a < 3; ++a) {
    if (std::abs(p[a] - b.lo[a]) <= tol || std::abs(p[a] - b.hi[a]) <= tol) return true;
  }
  return false;
}

// Whether the segment from a to b passes through the box's interior (slabs).
bool crosses(const Box& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  constexpr double kInside = 1e-7;  // a segment that only grazes a face does not count
  double t0 = 0, t1 = 1;
  for (int k = 0; k < 3; ++k) {
    const double lo = box.lo[k] + kInside, hi = box.hi[k] - kInside, d = b[k] - a[k];
    if (d == 0) {
      if (a[k] <= lo || a[k] >= hi) return false;
      continue;
    }
    double s0 = (lo - a[k]) / d, s1 = (hi - a[k]) / d;
    if (s0 > s1) std::swap(s0, s1);
    t0 = std::max(t0, s0);
    t1 = std::min(t1, s1);
    if (t0 >= t1) return false;
  }
  return true;
}

TEST(SimulateRoom, ReturnsLieOnTheRoomThroughTheTrueChain) {
  SimOptions o = noise_free("room");
  o.truth.scale = 2;
  o.truth.time_offset = 0.015;  // three pose periods: interpolation lands on poses
  o.duration = 10;
  const SimLog log = simulate(o);
  const Trajectory trajectory = log.trajectory();
  const LidarLog lidar = log.lidar_log();
  const Calibration& c = log.truth;
  ASSERT_EQ(lidar.num_points(), log.scans.size() * 961);  // closed room
  std::size_t off = 0, on_walls = 0, hidden = 0;
  for (std::size_t k = 0; k < lidar.num_scans(); ++k) {
    Eigen::Quaterniond q;
    Eigen::Vector3d t;
    ASSERT_TRUE(trajectory.interpolate(lidar.stamps[k] + c.time_offset, &q, &t));
    const Eigen::Vector3d o_G = c.scale * t + q * c.t_C_L();
    for (std::size_t i = lidar.scan_begin[k]; i < lidar.scan_begin[k + 1]; ++i) {
      const Eigen::Vector3d p_G = c.scale * t + q * (c.R_C_L() * lidar.points_L[i] + c.t_C_L());
      bool on = false;
      for (const Box& b : kRoomBoxes) on = on || on_surface(b, p_G, 1e-6);
      off += on ? 0 : 1;
      on_walls += on_surface(kRoomBoxes[0], p_G, 1e-6) ? 1 : 0;
      // The nearest surface: no furniture between the lidar and the point.
      for (std::size_t b = 1; b < std::size(kRoomBoxes); ++b) {
        hidden += crosses(kRoomBoxes[b], o_G, p_G) ? 1 : 0;
      }
    }
  }
  EXPECT_EQ(off, 0u) << "of " << lidar.num_points();
  EXPECT_EQ(hidden, 0u) << "of " << lidar.num_points();
  EXPECT_GT(on_walls, lidar.num_points() / 2);  // the check is not carried by the furniture
}

// ---- Scale, noise, motion, initial guess ----

TEST(Simulate, ScaleDividesReportedTranslations) {
  SimOptions o = noise_free("parking");
  o.duration = 2;
  const SimLog one = simulate(o);
  o.truth.scale = 2;
  const SimLog two = simulate(o);
  ASSERT_EQ(one.poses.size(), two.poses.size());
  for (std::size_t j = 0; j < one.poses.size(); ++j) {
    EXPECT_EQ(two.poses[j].t_G_C, 0.5 * one.poses[j].t_G_C);
    EXPECT_EQ(two.poses[j].q_G_C.coeffs(), one.poses[j].q_G_C.coeffs());
  }
  for (std::size_t k = 0; k < one.scans.size(); ++k) {
    EXPECT_EQ(two.scans[k].ranges, one.scans[k].ranges);  // the world does not scale
  }
}

double rms(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x * x;
  return std::sqrt(sum / static_cast<double>(v.size()));
}

double mean(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x;
  return sum / static_cast<double>(v.size());
}

TEST(Simulate, NoiseHasTheRequestedSpread) {
  SimOptions o;
  o.truth.scale = 0.5;
  o.pose_noise_pos = 0.04;
  o.pose_noise_rot = deg2rad(0.5);
  o.range_noise = 0.03;
  o.duration = 10;
  SimOptions c = noise_free("room");  // same seed: same true motion and rays
  c.duration = o.duration;
  const SimLog noisy = simulate(o);
  const SimLog clean = simulate(c);
  // noise_free keeps scale 1, so compare in metres.
  ASSERT_EQ(noisy.poses.size(), clean.poses.size());
  std::vector<double> dpos, drot, drange;
  for (std::size_t j = 0; j < noisy.poses.size(); ++j) {
    const Eigen::Vector3d d = o.truth.scale * noisy.poses[j].t_G_C - clean.poses[j].t_G_C;
    const Eigen::AngleAxisd e(noisy.poses[j].q_G_C * clean.poses[j].q_G_C.conjugate());
    const Eigen::Vector3d w = e.angle() * e.axis();  // R_noisy = Exp(w) R_true
    for (int a = 0; a < 3; ++a) {
      dpos.push_back(d[a]);
      drot.push_back(w[a]);
    }
  }
  for (std::size_t k = 0; k < noisy.scans.size(); ++k) {
    for (std::size_t i = 0; i < noisy.scans[k].ranges.size(); ++i) {
      const double a = noisy.scans[k].ranges[i], b = clean.scans[k].ranges[i];
      ASSERT_EQ(std::isfinite(a), std::isfinite(b));
      if (std::isfinite(b)) drange.push_back(a - b);
    }
  }
  EXPECT_NEAR(rms(dpos), 0.04, 0.004);
  EXPECT_NEAR(mean(dpos), 0, 0.002);
  EXPECT_NEAR(rms(drot), deg2rad(0.5), deg2rad(0.05));
  EXPECT_NEAR(mean(drot), 0, deg2rad(0.02));
  EXPECT_NEAR(rms(drange), 0.03, 0.001);
  EXPECT_NEAR(mean(drange), 0, 0.001);
}

// The research option keeps the white draw's fast part only: the same draw, its four-second
// means (the slow part, which a pose smoother cannot tell from motion) mostly gone, its spread
// kept.
TEST(Simulate, HighpassNoiseLosesItsSlowPart) {
  SimOptions white;
  white.duration = 40;
  white.beam_step = deg2rad(2);
  white.pose_noise_rot = 0;
  SimOptions fast = white;
  fast.pose_noise_highpass = 0.5;
  SimOptions c = noise_free("room");
  c.duration = white.duration;
  c.beam_step = white.beam_step;
  const SimLog a = simulate(white), b = simulate(fast), clean = simulate(c);
  ASSERT_EQ(a.poses.size(), clean.poses.size());
  ASSERT_EQ(b.poses.size(), clean.poses.size());
  const std::size_t window = 800;  // 4 s at 200 Hz
  std::vector<double> da, db, slow_a, slow_b;
  for (std::size_t begin = 0; begin + window <= clean.poses.size(); begin += window) {
    Eigen::Vector3d sum_a = Eigen::Vector3d::Zero(), sum_b = sum_a;
    for (std::size_t j = begin; j < begin + window; ++j) {
      const Eigen::Vector3d ea = a.poses[j].t_G_C - clean.poses[j].t_G_C;
      const Eigen::Vector3d eb = b.poses[j].t_G_C - clean.poses[j].t_G_C;
      sum_a += ea;
      sum_b += eb;
      for (int k = 0; k < 3; ++k) {
        da.push_back(ea[k]);
        db.push_back(eb[k]);
      }
    }
    for (int k = 0; k < 3; ++k) {
      slow_a.push_back(sum_a[k] / window);
      slow_b.push_back(sum_b[k] / window);
    }
  }
  EXPECT_NEAR(rms(db), rms(da), 0.02 * rms(da));  // the slow part is a sliver of the power
  EXPECT_NEAR(rms(slow_a), 0.05 / std::sqrt(800.0), 0.0006);  // white: sigma / sqrt(n)
  EXPECT_LT(rms(slow_b), 0.4 * rms(slow_a));  // 0.24 in expectation (box and Gaussian spectra)
}

TEST(Simulate, MotionStaysWithinItsAmplitudes) {
  SimOptions o = noise_free("plane_city");
  o.motion_translation = 1.5;
  o.motion_rotation = deg2rad(10);
  o.truth = Calibration{};
  o.beam_step = deg2rad(2);  // the poses are under test
  const SimLog log = simulate(o);
  Eigen::Vector3d lo = log.poses[0].t_G_C, hi = lo;
  Eigen::Vector3d rpy_lo(kPi, kPi, kPi), rpy_hi = -rpy_lo;
  for (const Pose& p : log.poses) {
    lo = lo.cwiseMin(p.t_G_C);
    hi = hi.cwiseMax(p.t_G_C);
    const Eigen::Vector3d rpy = rpy_from_rotation(p.q_G_C.toRotationMatrix());
    rpy_lo = rpy_lo.cwiseMin(rpy);
    rpy_hi = rpy_hi.cwiseMax(rpy);
  }
  const Eigen::Vector3d span = hi - lo;
  EXPECT_LE(span.x(), 3.0 + 1e-9);
  EXPECT_LE(span.y(), 3.0 + 1e-9);
  EXPECT_LE(span.z(), 1.0 + 1e-9);
  EXPECT_GT(span.x(), 1.0);  // it moves, on every axis
  EXPECT_GT(span.y(), 1.0);
  EXPECT_GT(span.z(), 0.3);
  for (int a = 0; a < 2; ++a) {
    EXPECT_LE(std::max(-rpy_lo[a], rpy_hi[a]), deg2rad(10) + 1e-9);
    EXPECT_GT(rpy_hi[a] - rpy_lo[a], deg2rad(5));
  }
  EXPECT_LE(std::max(-rpy_lo[2], rpy_hi[2]), deg2rad(40) + 1e-9);
  EXPECT_GT(rpy_hi[2] - rpy_lo[2], deg2rad(20));

  o.motion_translation = 0;
  o.motion_rotation = 0;
  const SimLog still_log = simulate(o);
  for (const Pose& p : still_log.poses) {
    EXPECT_EQ(p.t_G_C, still_log.poses[0].t_G_C);
    EXPECT_EQ(p.q_G_C.coeffs(), still_log.poses[0].q_G_C.coeffs());
  }
}

TEST(Simulate, InitialGuessMovesEachParameterByItsAmount) {
  SimOptions o;
  o.duration = 0.1;
  o.truth.time_offset = 0.05;
  bool plus = false, minus = false;
  for (std::uint32_t seed = 1; seed <= 8; ++seed) {
    o.seed = seed;
    const SimLog log = simulate(o);
    const Calibration& t = log.truth;
    const Calibration& i = log.initial;
    EXPECT_NEAR(std::abs(i.x - t.x), o.init_translation, 1e-12);
    EXPECT_NEAR(std::abs(i.y - t.y), o.init_translation, 1e-12);
    EXPECT_NEAR(std::abs(i.z - t.z), o.init_translation, 1e-12);
    EXPECT_NEAR(std::abs(i.roll - t.roll), o.init_rotation, 1e-12);
    EXPECT_NEAR(std::abs(i.pitch - t.pitch), o.init_rotation, 1e-12);
    EXPECT_NEAR(std::abs(i.yaw - t.yaw), o.init_rotation, 1e-12);
    EXPECT_NEAR(std::abs(i.scale / t.scale - 1), o.init_scale, 1e-12);
    EXPECT_EQ(i.time_offset, 0);
    plus = plus || i.x > t.x;
    minus = minus || i.x < t.x;
  }
  EXPECT_TRUE(plus && minus);  // the signs are drawn
}

// ---- Every environment ----

TEST(Simulate, EveryEnvironmentIsSeenAndClearOfThePlatform) {
  for (const std::string& env : sim_environments()) {
    SimOptions o = noise_free(env);
    o.beam_step = deg2rad(2);
    const SimLog log = simulate(o);
    std::size_t returns = 0, beams = 0;
    double nearest = o.range_max;
    for (const LaserScan& s : log.scans) {
      for (double r : s.ranges) {
        ++beams;
        if (!s.is_return(r)) continue;
        ++returns;
        nearest = std::min(nearest, r);
      }
    }
    EXPECT_GT(static_cast<double>(returns), 0.5 * static_cast<double>(beams)) << env;
    EXPECT_GT(nearest, 1.0) << env;  // the geometry keeps its distance
  }
}

}  // namespace
}  // namespace rqecal
