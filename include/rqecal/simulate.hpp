#pragma once
// A simulator of a 2D lidar and an egomotion sensor on a platform moving in all six degrees of
// freedom through a world of exact primitives (convex polyhedra, cylinders, spheres).
//
// Clocks: the platform is at its true pose at true time T. The egomotion sensor stamps its poses
// with T; the lidar stamps a scan taken at T with T - time_offset, so that a scan stamped tau
// uses the pose at tau + time_offset (the convention of the cost).
// Poses are reported in egomotion units: true translation (plus noise) divided by the scale.
#include <cstdint>
#include <string>
#include <vector>

#include "rqecal/calibration.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/lidar.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

struct SimOptions {
  std::string env = "room";  // room, parking, plane_city, forest, triangles
  std::uint32_t seed = 1;    // the motion, the initial guess and (by default) the noise
  // The range and pose noise draws; 0 uses `seed`. Another value keeps the trajectory and draws
  // new noise, which tells a bias of the method from the variance of one draw.
  std::uint32_t noise_seed = 0;
  std::uint32_t noise_seed_used() const { return noise_seed != 0 ? noise_seed : seed; }
  double duration = 20;  // s

  // Lidar (Hokuyo UTM-30LX as modelled in the paper).
  double lidar_rate = 40;               // Hz
  double field_of_view = deg2rad(240);  // rad, centred on the lidar's x axis
  double beam_step = deg2rad(0.25);     // rad
  double range_min = 0.1;               // m
  double range_max = 20;                // m
  double range_noise = 0.05;            // m, Gaussian

  // Egomotion sensor.
  double pose_rate = 200;              // Hz
  double pose_noise_pos = 0.05;        // m, Gaussian per axis, before scaling
  double pose_noise_rot = deg2rad(1);  // rad, Gaussian per axis, R = Exp(noise) R_true
  // Research: with S > 0 the pose noise loses its slow part, a Gaussian moving average of std S
  // seconds subtracted from the white draw, to tell which of its frequencies move the calibration
  // (docs/cost.md); 0: white, the paper's.
  double pose_noise_highpass = 0;

  // Platform motion: sums of sinusoids about the world's free centre.
  double motion_translation = 1.0;       // m, amplitude per axis (z uses a third of it)
  double motion_rotation = deg2rad(15);  // rad, amplitude of roll and pitch (yaw: 4x)

  // Truth; scale = metres per egomotion unit, time_offset in seconds.
  Calibration truth{0.10, -0.05, 0.20, deg2rad(2), deg2rad(-3), deg2rad(5), 1.0, 0.0};

  // The initial guess written beside the truth: each translation axis, rotation axis and the
  // scale moved by these amounts with a random sign.
  double init_translation = 0.05;     // m
  double init_rotation = deg2rad(5);  // rad
  double init_scale = 0.10;           // relative

  bool IsValid(std::string* why) const;
};

struct SimLog {
  std::vector<Pose> poses;       // egomotion poses, egomotion units, noisy
  std::vector<LaserScan> scans;  // lidar clock
  Calibration truth;
  Calibration initial;

  LidarLog lidar_log() const;
  Trajectory trajectory() const { return Trajectory(poses); }
};

// The environments simulate() knows.
std::vector<std::string> sim_environments();

// Deterministic for given options (seeded std::mt19937).
SimLog simulate(const SimOptions& options);

}  // namespace rqecal
