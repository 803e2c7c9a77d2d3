// The paper's simulation study: for each environment and seed, simulate a log, calibrate all
// seven Sim(3) parameters from the simulator's perturbed guess (5 cm, 5 degrees, 10 % scale off),
// and report mean (std) absolute errors beside the paper's table. Writes <out>.csv (one row per
// run) and <out>.md.
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>

#include "rqecal/calibrate.hpp"
#include "rqecal/io.hpp"
#include "rqecal/simulate.hpp"

using namespace rqecal;

namespace {

// The paper's Table (mean absolute error): x, y, z mm; roll, pitch, yaw deg; scale x1e-3.
const std::map<std::string, std::array<double, 7>> kPaper = {
    {"room", {2.8, 3.1, 5.2, 0.22, 0.051, 0.24, 0.33}},
    {"parking", {4.5, 4.8, 5.2, 0.37, 0.11, 0.37, 1.2}},
    {"plane_city", {4.1, 5.2, 4.0, 0.38, 0.18, 0.35, 0.69}},
    {"forest", {4.6, 3.9, 2.9, 0.32, 0.074, 0.35, 0.73}},
    {"triangles", {3.0, 2.9, 4.6, 0.64, 0.10, 0.61, 0.47}}};

std::array<double, 7> errors(const Calibration& c, const Calibration& truth) {
  return {1000 * std::abs(c.x - truth.x),           1000 * std::abs(c.y - truth.y),
          1000 * std::abs(c.z - truth.z),           rad2deg(std::abs(c.roll - truth.roll)),
          rad2deg(std::abs(c.pitch - truth.pitch)), rad2deg(std::abs(c.yaw - truth.yaw)),
          1000 * std::abs(c.scale - truth.scale)};
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"The paper's simulation study (Sim(3) calibration errors per environment)"};
  std::string envs = "room,parking,plane_city,forest,triangles", cost = "mean", out;
  int seeds = 10;
  double duration = 20, beam_deg = 0.25, smooth = 0.2;
  double noise_pos = 0.05, noise_rot_deg = 1;
  bool fix_scale = false, taper = false;
  app.add_option("--envs", envs, "Environments, comma-separated")->capture_default_str();
  app.add_option("--seeds", seeds, "Trajectories per environment (seeds 1..N)")
      ->capture_default_str();
  app.add_option("--duration", duration, "Log length, s")->capture_default_str();
  app.add_option("--beam-deg", beam_deg, "Angle between beams, degrees (paper: 0.25)")
      ->capture_default_str();
  app.add_option("--cost", cost, "paper, mean or point-mean")->capture_default_str();
  app.add_option("--smooth-poses", smooth, "Pose smoothing window, s (0: off)")
      ->capture_default_str();
  app.add_option("--pose-noise-pos", noise_pos, "Simulated pose position noise, m")
      ->capture_default_str();
  app.add_option("--pose-noise-rot-deg", noise_rot_deg, "Simulated pose rotation noise, degrees")
      ->capture_default_str();
  app.add_flag("--taper", taper, "Tapered cutoff (1 - d^2/r^2)^2");
  app.add_flag("--fix-scale", fix_scale, "Hold the scale at its truth (6-DoF)");
  app.add_option("--out", out, "Output prefix (writes <out>.csv and <out>.md)")->required();
  CLI11_PARSE(app, argc, argv);

  std::string csv =
      "env,seed,x_mm,y_mm,z_mm,roll_deg,pitch_deg,yaw_deg,scale_1e3,evaluations,"
      "seconds,final_cost,truth_cost\n";
  std::string md =
      "| env | runs | x mm | y mm | z mm | roll ° | pitch ° | yaw ° | scale ×1e-3 | "
      "s/run |\n|---|---|---|---|---|---|---|---|---|---|\n";
  std::stringstream list(envs);
  std::string env;
  char buf[512];
  double total_seconds = 0;
  while (std::getline(list, env, ',')) {
    std::vector<std::array<double, 7>> runs;
    double env_seconds = 0;
    for (int seed = 1; seed <= seeds; ++seed) {
      SimOptions sim;
      sim.env = env;
      sim.seed = static_cast<std::uint32_t>(seed);
      sim.duration = duration;
      sim.beam_step = deg2rad(beam_deg);
      sim.pose_noise_pos = noise_pos;
      sim.pose_noise_rot = deg2rad(noise_rot_deg);
      const SimLog log = simulate(sim);
      const LidarLog scans = log.lidar_log();
      const Trajectory poses =
          smooth > 0 ? smooth_trajectory(log.trajectory(), smooth) : log.trajectory();
      CostOptions cost_options;
      cost_options.sigma = 0.05;
      cost_options.radius = 0.15;
      cost_options.kind = cost_kind_from_name(cost);
      cost_options.taper = taper;
      CostFunction cost_function(scans, poses, cost_options, make_opencl_backend());
      CalibrateOptions options;
      options.initial = log.initial;
      if (fix_scale) options.initial.scale = log.truth.scale;
      options.free[kScale] = !fix_scale;
      const CalibrationReport r = calibrate(cost_function, options);
      const double truth_cost = cost_function.evaluate(log.truth).cost;
      const auto e = errors(r.result, log.truth);
      runs.push_back(e);
      env_seconds += r.seconds;
      std::snprintf(buf, sizeof buf,
                    "%s,%d,%.3f,%.3f,%.3f,%.4f,%.4f,%.4f,%.4f,%d,%.2f,%.10g,%.10g\n", env.c_str(),
                    seed, e[0], e[1], e[2], e[3], e[4], e[5], e[6], r.evaluations, r.seconds,
                    r.final_cost, truth_cost);
      csv += buf;
      std::fprintf(stderr, "%s", buf);
    }
    total_seconds += env_seconds;
    std::string row = "| " + env + " | " + std::to_string(runs.size()) + " |";
    for (int c = 0; c < 7; ++c) {
      double mean = 0, var = 0;
      for (const auto& e : runs) mean += e[c] / runs.size();
      for (const auto& e : runs) var += (e[c] - mean) * (e[c] - mean) / runs.size();
      std::snprintf(buf, sizeof buf, " %.3g (%.2g) / %.2g |", mean, std::sqrt(var),
                    kPaper.count(env) ? kPaper.at(env)[c] : NAN);
      row += buf;
    }
    std::snprintf(buf, sizeof buf, " %.0f |\n", env_seconds / runs.size());
    md += row + buf;
  }
  std::snprintf(buf, sizeof buf,
                "\nEach cell: rqecal mean (std) / the paper's mean absolute error. %s cost, "
                "%s, %d seeds, %.0f s logs, %.2f° beams, pose smoothing %.2f s; %.0f s in all.\n",
                cost.c_str(), fix_scale ? "scale held (6-DoF)" : "all seven parameters", seeds,
                duration, beam_deg, smooth, total_seconds);
  md += buf;
  write_text_file(out + ".csv", csv);
  write_text_file(out + ".md", md);
  std::printf("%s", md.c_str());
  return 0;
}
