// The paper's simulation study: for each environment and seed, simulate a log, calibrate all
// seven Sim(3) parameters from the simulator's perturbed guess (5 cm, 5 degrees, 10 % scale off),
// and report mean (std) absolute errors beside the paper's table. Writes <out>.csv (one row per
// run) and <out>.md.
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <map>
#include <optional>
#include <sstream>

#include "cli/cost_flags.hpp"
#include "rqecal/calibrate.hpp"
#include "rqecal/error.hpp"
#include "rqecal/io.hpp"
#include "rqecal/plane_refinement.hpp"
#include "rqecal/pose_correction.hpp"
#include "rqecal/simulate.hpp"

using namespace rqecal;
using rqecal::cli::association_from;
using rqecal::cli::at_least;
using rqecal::cli::format_g;
using rqecal::cli::refine_or_keep;
using rqecal::cli::refines_on_planes;

namespace {

// The paper's Table (mean absolute error): x, y, z mm; roll, pitch, yaw deg; scale x1e-3.
const std::map<std::string, std::array<double, 7>> kPaper = {
    {"room", {2.8, 3.1, 5.2, 0.22, 0.051, 0.24, 0.33}},
    {"parking", {4.5, 4.8, 5.2, 0.37, 0.11, 0.37, 1.2}},
    {"plane_city", {4.1, 5.2, 4.0, 0.38, 0.18, 0.35, 0.69}},
    {"forest", {4.6, 3.9, 2.9, 0.32, 0.074, 0.35, 0.73}},
    {"triangles", {3.0, 2.9, 4.6, 0.64, 0.10, 0.61, 0.47}}};

// Result minus truth in the table's units: mm, degrees, 1e-3.
std::array<double, 7> signed_errors(const Calibration& c, const Calibration& truth) {
  return {1000 * (c.x - truth.x),        1000 * (c.y - truth.y),         1000 * (c.z - truth.z),
          rad2deg(c.roll - truth.roll),  rad2deg(c.pitch - truth.pitch), rad2deg(c.yaw - truth.yaw),
          1000 * (c.scale - truth.scale)};
}

// The seven error columns of both CSVs: their header and one row's values (mm, deg, 1e-3).
constexpr const char* kErrorHeader = "x_mm,y_mm,z_mm,roll_deg,pitch_deg,yaw_deg,scale_1e3";
std::string error_fields(const std::array<double, 7>& e) {
  char text[160];
  std::snprintf(text, sizeof text, "%.3f,%.3f,%.3f,%.4f,%.4f,%.4f,%.4f", e[0], e[1], e[2], e[3],
                e[4], e[5], e[6]);
  return text;
}

// The refinement's options that differ from its defaults, as ", name value" for the table's note.
std::string refinement_note(const PlaneRefinementOptions& o) {
  const PlaneRefinementOptions d;
  std::string note;
  const auto add = [&note](bool is_default, const std::string& text) {
    if (!is_default) note += ", " + text;
  };
  add(o.patch_flatness == d.patch_flatness,
      "patches flat within " + format_g(o.patch_flatness) + " m");
  add(o.first_round_flatness == d.first_round_flatness,
      "the first round's within " + format_g(o.first_round_flatness) + " m");
  add(o.patch_size == d.patch_size, "voxels of " + format_g(o.patch_size) + " m");
  add(o.patch_trim == d.patch_trim,
      o.patch_trim > 0 ? "patches trimmed at " + format_g(o.patch_trim) + " robust stds"
                       : "patches not trimmed");
  add(o.node_spacing == d.node_spacing, "nodes every " + format_g(o.node_spacing) + " s");
  add(o.smoothness == d.smoothness, "smoothness " + format_g(o.smoothness));
  add(o.voxel_grids == d.voxel_grids, std::to_string(o.voxel_grids) + " voxel grids");
  add(o.first_voxel_grid == d.first_voxel_grid,
      "first voxel grid " + std::to_string(o.first_voxel_grid));
  add(o.iterations == d.iterations, std::to_string(o.iterations) + " steps a round");
  add(o.association_rounds == d.association_rounds,
      std::to_string(o.association_rounds) + " rounds");
  return note;
}

// ",true x,y,z,left x,y,z" per world axis, rms over the correction's nodes: of the true slow
// rotation residual (deg) and of what `estimate` left of it, then the same for positions (mm,
// egomotion units; empty where the positions were not corrected).
std::string residual_fields(const PoseCorrection& truth, const PoseCorrection& estimate) {
  Eigen::Array3d true_rot = Eigen::Array3d::Zero(), left_rot = true_rot;
  Eigen::Array3d true_pos = true_rot, left_pos = true_rot;
  const std::size_t nodes = estimate.theta.size();
  for (std::size_t n = 0; n < nodes; ++n) {
    const double t = estimate.t0 + static_cast<double>(n) * estimate.spacing;
    const Eigen::Vector3d theta = truth.at(t);
    true_rot += theta.array().square();
    left_rot += (theta - estimate.theta[n]).array().square();
    const Eigen::Vector3d delta = truth.delta_at(t);
    true_pos += delta.array().square();
    if (!estimate.delta.empty()) left_pos += (delta - estimate.delta[n]).array().square();
  }
  const auto rms = [&](const Eigen::Array3d& a, double unit) {
    const Eigen::Array3d v = unit * (a / static_cast<double>(nodes)).sqrt();
    char text[96];
    std::snprintf(text, sizeof text, ",%.4f,%.4f,%.4f", v[0], v[1], v[2]);
    return std::string(text);
  };
  return rms(true_rot, rad2deg(1.0)) + rms(left_rot, rad2deg(1.0)) + rms(true_pos, 1e3) +
         (estimate.delta.empty() ? std::string(",,,") : rms(left_pos, 1e3));
}

int run_study(int argc, char** argv) {
  CLI::App app{"The paper's simulation study (Sim(3) calibration errors per environment)"};
  std::string envs = "room,parking,plane_city,forest,triangles", out;
  int seeds = 10;
  double duration = 20, beam_deg = 0.25, smooth = 0.2;
  double noise_pos = 0.05, noise_rot_deg = 1, smooth_ranges_deg = 4;
  bool fix_scale = false;
  std::string schedule = "auto";
  std::string max_errors;
  std::size_t thin = 1;
  double range_noise = 0.05;
  std::string seed_list;
  std::uint32_t noise_seed = 0;
  double highpass = 0;
  // Shown as SimOptions' default; applied only when given, so the default keeps its own bits.
  double motion_rotation_deg = rad2deg(SimOptions{}.motion_rotation);
  double motion_translation = SimOptions{}.motion_translation;
  std::string restarts = "auto";
  int coarse_restarts = -1;
  std::string xtol = "auto";
  std::size_t coarse_stride_factor = 1;
  bool planes_coarse = false;
  std::string rounds_csv, before_csv, residual_csv;
  bool correction_at_truth = false;
  int correct_poses = -1;
  PoseCorrectionOptions correction;
  std::string oracle = "none";
  std::string refine = "auto";
  bool refine_from_truth = false;
  PlaneRefinementOptions refinement;
  // The cost model as rqecal calibrate takes it: the same flags and defaults.
  rqecal::cli::CostModelFlags model("point-mean", /*allow_auto_precision=*/true);
  int correction_positions = 0;
  app.add_option("--envs", envs, "Environments, comma-separated")->capture_default_str();
  app.add_option("--seeds", seeds, "Trajectories per environment (seeds 1..N)")
      ->capture_default_str();
  app.add_option("--duration", duration, "Log length, s")->capture_default_str();
  app.add_option("--beam-deg", beam_deg, "Angle between beams, degrees (paper: 0.25)")
      ->capture_default_str();
  app.add_option("--smooth-poses", smooth, "Pose smoothing window, s (0: off)")
      ->capture_default_str();
  app.add_option("--pose-noise-pos", noise_pos, "Simulated pose position noise, m")
      ->capture_default_str();
  app.add_option("--pose-noise-rot-deg", noise_rot_deg, "Simulated pose rotation noise, degrees")
      ->capture_default_str();
  const CLI::Option* motion_rotation_flag =
      app.add_option("--motion-rotation-deg", motion_rotation_deg,
                     "Research: the simulated platform's roll and pitch amplitude, degrees (yaw: "
                     "4x)")
          ->capture_default_str();
  app.add_option(
         "--motion-translation", motion_translation,
         "Research: the simulated platform's translation amplitude per axis, m (z: a third)")
      ->capture_default_str();
  app.add_option("--schedule", schedule, "auto (coarse stages first, as rqecal calibrate) or none")
      ->capture_default_str();
  app.add_flag("--plane-smear-coarse", planes_coarse,
               "Research: smear (or the plane kernel) in the coarse stages too");
  app.add_option("--smooth-ranges-deg", smooth_ranges_deg,
                 "Range smoothing half-window, degrees (0: off; default as rqecal calibrate)")
      ->capture_default_str();
  app.add_option("--thin", thin,
                 "Keep every k-th return of each scan after range smoothing (rqecal --thin)")
      ->check(at_least(1, "a whole number"))
      ->capture_default_str();
  app.add_option("--range-noise", range_noise, "Simulated lidar range noise, m")
      ->capture_default_str();
  app.add_option("--seed-list", seed_list, "Seeds, comma-separated (instead of 1..--seeds)");
  app.add_option("--noise-seed", noise_seed,
                 "Seed of the simulated noise for every run (0: each run's own seed): the same "
                 "trajectories under another noise draw")
      ->capture_default_str();
  app.add_option("--pose-noise-highpass", highpass,
                 "Research: remove the pose noise's slow part, a Gaussian moving average of this "
                 "std deviation, s (0: white noise, the paper's)")
      ->capture_default_str();
  app.add_flag("--fix-scale", fix_scale, "Hold the scale at its truth (6-DoF)");
  app.add_option("--max-errors", max_errors,
                 "Fail (exit 1) when a run's error exceeds these: x,y,z,roll,pitch,yaw,scale in "
                 "mm, deg, 1e-3 (the reduced study's ctest)");
  app.add_option("--restarts", restarts,
                 "Further search rounds from the best point in the final stage (rqecal "
                 "--restarts; auto: none where the result is refined on planes, else 2)")
      ->capture_default_str();
  app.add_option("--xtol", xtol,
                 "The final stage's tolerance in initial steps (rqecal --xtol; auto: the coarse "
                 "stages' where the result is refined on planes, else 0.01)")
      ->capture_default_str();
  app.add_option("--coarse-restarts", coarse_restarts,
                 "Restarts in the coarse stages (-1: the schedule's own, 0; as rqecal calibrate)")
      ->capture_default_str();
  app.add_option("--coarse-stride-factor", coarse_stride_factor,
                 "Multiply the coarse stages' return strides by this (1: as rqecal calibrate)")
      ->capture_default_str()
      ->check(at_least(1, "a whole number"));
  app.add_option("--rounds-csv", rounds_csv,
                 "Also write each search round's end here: evaluations and the best result so "
                 "far in that stage, so that fewer restarts can be judged from one run");
  app.add_option("--correct-poses", correct_poses,
                 "Rounds of pose correction after the search (-1: as rqecal calibrate, 1 with "
                 "pose smoothing, else 0)")
      ->capture_default_str();
  app.add_option("--correction-spacing", correction.node_spacing,
                 "Research: the pose correction's node spacing, s")
      ->capture_default_str();
  app.add_option("--correction-weight", correction.data_weight,
                 "Research: the pose correction's data weight against its prior")
      ->capture_default_str();
  app.add_option("--correction-prior-factor", correction.prior_factor,
                 "Research: the pose correction's prior std over the white noise on one node")
      ->capture_default_str();
  app.add_option("--correction-positions", correction_positions,
                 "Research: also correct the positions on these world axes (0: none; 2: x and "
                 "y; 3: x, y and z)")
      ->check(CLI::IsMember({0, 2, 3}))
      ->capture_default_str();
  app.add_flag("--correction-project", correction.project_out_calibration,
               "Research: take out of the pose correction what the calibration could explain");
  app.add_flag(
      "--correction-plane-kernel", correction.plane_kernel,
      "Research: the pose correction's cost uses the plane kernel where the search's does");
  app.add_option("--correction-gap", correction.min_scan_gap,
                 "Research: the scan gap of the pose correction's pairs (0: the cost's)")
      ->capture_default_str();
  app.add_option("--correction-max-pairs", correction.max_pairs,
                 "Research: the pose correction's returns are thinned until at most this many "
                 "pairs are left")
      ->capture_default_str();
  app.add_flag("--correction-joint", correction.joint_calibration,
               "Research: free the calibration in the pose correction too (no prior on it)");
  app.add_option("--refine", refine,
                 "After the search: none, planes (the joint refinement of the calibration "
                 "and the trajectory on planar patches), or auto: planes with --smooth-poses, "
                 "the search's result kept where it cannot refine (as rqecal calibrate --refine)")
      ->check(CLI::IsMember({"auto", "none", "planes"}))
      ->capture_default_str();
  app.add_option("--refine-flatness", refinement.patch_flatness,
                 "Research: the refinement's patch flatness, m")
      ->capture_default_str();
  app.add_option("--refine-first-flatness", refinement.first_round_flatness,
                 "Research: the refinement's first association round's patch flatness, m (at "
                 "most --refine-flatness: the same patches in every round)")
      ->capture_default_str();
  app.add_option("--refine-trim", refinement.patch_trim,
                 "Research: the refinement's patch trim, robust stds (0: none)")
      ->capture_default_str();
  app.add_option("--refine-patch", refinement.patch_size,
                 "Research: the refinement's largest patch, m")
      ->capture_default_str();
  app.add_option("--refine-spacing", refinement.node_spacing,
                 "Research: the refinement's node spacing, s")
      ->capture_default_str();
  app.add_option("--refine-iterations", refinement.iterations,
                 "Research: the refinement's Gauss-Newton steps per association round")
      ->capture_default_str();
  app.add_option("--refine-rounds", refinement.association_rounds,
                 "Research: the refinement's association rounds")
      ->capture_default_str();
  app.add_flag("--refine-from-truth", refine_from_truth,
               "Research: start the refinement 1 cm / 0.1 deg / 0.5 % from the truth, not at "
               "the search's result");
  app.add_option("--refine-grids", refinement.voxel_grids,
                 "Research: the refinement's voxel grids, each return on a patch of each")
      ->check(at_least(1, "a whole number"))
      ->capture_default_str();
  app.add_option("--refine-first-grid", refinement.first_voxel_grid,
                 "Research: the refinement's first voxel grid placement")
      ->check(at_least(0, "a whole number"))
      ->capture_default_str();
  app.add_option("--refine-smoothness", refinement.smoothness,
                 "Research: the refinement's smoothness weight, in raw poses")
      ->capture_default_str();
  app.add_option("--oracle", oracle,
                 "Research: give the search the smoothed poses less their true slow residual "
                 "(hat-function means on --correction-spacing nodes, linear between): none, "
                 "rotation, position or all; yaw or tilt: only the rotation about the world's "
                 "vertical, or about its horizontal axes")
      ->check(CLI::IsMember({"none", "rotation", "position", "all", "yaw", "tilt"}))
      ->capture_default_str();
  app.add_option("--before-csv", before_csv,
                 "Also write each run's signed errors before the pose correction (round 0) and "
                 "after each round here, so that one run measures the rounds paired");
  app.add_option("--residual-csv", residual_csv,
                 "Research: also write, per run and pose-correction round, the rms over nodes of "
                 "the true slow rotation residual about each world axis and of what the "
                 "correction left of it (deg), and the same for positions (mm) where corrected: "
                 "how much of the residual the lidar-based estimate recovers (bench/crb.py gives "
                 "what the data allow)");
  app.add_flag("--correction-at-truth", correction_at_truth,
               "Research, with --residual-csv: also estimate the first correction with the "
               "calibration held at the truth (round 0), to tell the cost's view of the pose "
               "noise from the calibration error's");
  app.add_option("--out", out, "Output prefix (writes <out>.csv and <out>.md)")->required();
  model.add(&app);
  CLI11_PARSE(app, argc, argv);
  const CostOptions study_options = model.cost_options();  // checked before the first run
  const bool refines = refines_on_planes(refine, smooth);
  if (std::string why; refines && !refinement.IsValid(&why)) {  // not a study of skipped runs
    std::fprintf(stderr, "paper_study: the refinement's options: %s\n", why.c_str());
    return 2;
  }
  const int search_restarts_used = rqecal::cli::search_restarts(restarts, refines);
  const double search_xtol_used = rqecal::cli::search_xtol(xtol, refines);
  OpenClOptions grid;
  std::array<double, 7> bounds;
  bounds.fill(INFINITY);
  if (!max_errors.empty()) {
    std::stringstream in(max_errors);
    std::string item;
    for (std::size_t c = 0; c < bounds.size(); ++c) {
      if (!std::getline(in, item, ',')) {
        std::fprintf(stderr, "--max-errors: expected 7 comma-separated numbers\n");
        return 2;
      }
      try {
        bounds[c] = std::stod(item);
      } catch (const std::exception&) {
        std::fprintf(stderr, "--max-errors: '%s' is not a number\n", item.c_str());
        return 2;
      }
    }
  }
  std::vector<int> seed_ids;
  if (seed_list.empty()) {
    for (int seed = 1; seed <= seeds; ++seed) seed_ids.push_back(seed);
  } else {
    std::stringstream in(seed_list);
    std::string item;
    while (std::getline(in, item, ',')) {
      try {
        seed_ids.push_back(std::stoi(item));
      } catch (const std::exception&) {
        std::fprintf(stderr, "--seed-list: '%s' is not a seed\n", item.c_str());
        return 2;
      }
    }
  }
  const char* kColumns[] = {"x mm",      "y mm",    "z mm",      "roll deg",
                            "pitch deg", "yaw deg", "scale 1e-3"};
  int over = 0;

  std::string csv =
      std::string("env,seed,") + kErrorHeader + ",evaluations,seconds,final_cost,truth_cost\n";
  std::string md =
      "| env | runs | x mm | y mm | z mm | roll ° | pitch ° | yaw ° | scale ×1e-3 | "
      "s/run |\n|---|---|---|---|---|---|---|---|---|---|\n";
  std::string rounds =
      std::string("env,seed,stage,round,evaluations,") + kErrorHeader + ",best_cost\n";
  std::string before = std::string("env,seed,round,") + kErrorHeader + "\n";
  std::string residuals =
      "env,seed,round,true_rot_x_deg,true_rot_y_deg,true_rot_z_deg,left_rot_x_deg,"
      "left_rot_y_deg,left_rot_z_deg,true_pos_x_mm,true_pos_y_mm,true_pos_z_mm,left_pos_x_mm,"
      "left_pos_y_mm,left_pos_z_mm\n";
  const int correction_rounds =
      correct_poses >= 0 ? correct_poses : (smooth > 0 ? kDefaultPoseCorrectionRounds : 0);
  std::stringstream list(envs);
  std::string env;
  char buf[512];
  double total_seconds = 0;
  while (std::getline(list, env, ',')) {
    std::vector<std::array<double, 7>> runs;
    double env_seconds = 0;
    for (int seed : seed_ids) {
      SimOptions sim;
      sim.env = env;
      sim.seed = static_cast<std::uint32_t>(seed);
      sim.noise_seed = noise_seed;
      sim.duration = duration;
      sim.beam_step = deg2rad(beam_deg);
      sim.pose_noise_pos = noise_pos;
      sim.pose_noise_rot = deg2rad(noise_rot_deg);
      sim.range_noise = range_noise;
      sim.pose_noise_highpass = highpass;
      if (motion_rotation_flag->count() > 0) sim.motion_rotation = deg2rad(motion_rotation_deg);
      sim.motion_translation = motion_translation;
      const SimLog log = simulate(sim);
      const auto noise_free_trajectory = [&] {  // the same motion, for the research diagnostics
        SimOptions clean = sim;
        clean.pose_noise_pos = 0;
        clean.pose_noise_rot = 0;
        return simulate(clean).trajectory();
      };
      const LidarLog raw = log.lidar_log();
      LidarLog smoothed;  // every return: the refinement's association
      const LidarLog scans = raw.prepared(deg2rad(smooth_ranges_deg), thin, &smoothed);
      Trajectory poses =
          smooth > 0 ? smooth_trajectory(log.trajectory(), smooth) : log.trajectory();
      if (oracle != "none") {
        PoseCorrection residual =
            true_slow_residual(poses, noise_free_trajectory(), correction.node_spacing);
        if (oracle == "rotation" || oracle == "yaw" || oracle == "tilt") residual.delta.clear();
        for (Eigen::Vector3d& theta : residual.theta) {
          if (oracle == "yaw") theta.head<2>().setZero();
          if (oracle == "tilt") theta.z() = 0;
        }
        if (oracle == "position") {
          for (Eigen::Vector3d& theta : residual.theta) theta.setZero();
        }
        poses = residual.apply(poses);
      }
      const double white_rotation =
          smooth > 0 ? white_rotation_noise(log.trajectory(), poses) : 0.0;
      const CostOptions cost_options = model.cost_options(white_rotation);
      CalibrateOptions options;
      options.initial = log.initial;
      if (fix_scale) options.initial.scale = log.truth.scale;
      options.free[kScale] = !fix_scale;
      options.restarts = search_restarts_used;
      options.xtol = search_xtol_used;
      std::vector<KernelStage> stages;
      if (schedule == "auto") {
        stages = default_coarse_stages(cost_options.sigma, cost_options.radius);
      }
      for (KernelStage& stage : stages) {
        if (coarse_restarts >= 0) stage.restarts = coarse_restarts;
        stage.stride *= coarse_stride_factor;
        stage.planes = planes_coarse;
      }
      stages.push_back({cost_options.sigma, cost_options.radius});
      grid.grid_float = model.grid_float(true, scans, poses, options, cost_options, stages);
      // Per (stage, round): the stage's evaluations and best point when the round ended.
      struct RoundEnd {
        int evaluations;
        Calibration best;
        double best_cost;
      };
      std::map<std::pair<int, int>, RoundEnd> round_ends;
      Calibration best;  // of the running stage: a stage's first evaluation is its first best
      if (!rounds_csv.empty()) {
        options.progress = [&](const CalibrationProgress& p) {
          if (p.cost <= p.best_cost) best = p.current;
          round_ends[{p.stage, p.round}] = {p.evaluation, best, p.best_cost};
        };
      }
      CalibrationReport r;
      try {
        PoseCorrectionOptions run_correction = correction;
        if (correction_positions > 0 && smooth > 0) {
          run_correction.position_noise = white_position_noise(log.trajectory(), poses);
          run_correction.position_axes = correction_positions;
        }
        const CorrectedCalibrationReport corrected = calibrate_correcting_poses(
            scans, poses, cost_options, stages, options, [&] { return make_opencl_backend(grid); },
            correction_rounds, white_rotation, run_correction);
        r = corrected.calibration;
        const std::optional<PlaneRefinementReport> refined = refine_or_keep(
            refine, smooth,
            [&] {
              Calibration refine_start = r.result;
              if (refine_from_truth) {
                refine_start = log.truth;
                refine_start.x += 0.01;
                refine_start.y -= 0.01;
                refine_start.z += 0.01;
                refine_start.roll += deg2rad(0.1);
                refine_start.pitch += deg2rad(0.1);
                refine_start.yaw += deg2rad(0.1);
                refine_start.scale *= 1.005;
              }
              return refine_on_planes(raw, log.trajectory(), poses, refine_start, options.free,
                                      refinement,
                                      association_from(smoothed, smooth_ranges_deg, refinement));
            },
            [&](const Error& e) {
              std::fprintf(stderr, "%s %d: not refined: %s\n", env.c_str(), seed, e.what());
            });
        if (refined) {
          const std::array<double, 7> j = signed_errors(r.result, log.truth);
          std::fprintf(stderr,
                       "searched %s %d: %.3f %.3f %.3f mm %.4f %.4f %.4f deg %.4f e-3; refined on "
                       "%zu patches (%zu of %zu returns) in %.1f s, range noise %.1f mm\n",
                       env.c_str(), seed, j[0], j[1], j[2], j[3], j[4], j[5], j[6],
                       refined->patches, refined->returns_on_patches, refined->returns,
                       refined->seconds, 1e3 * refined->range_noise);
          r.result = refined->result;
          r.seconds += refined->seconds;
        }
        if (!residual_csv.empty()) {
          const Trajectory truth = noise_free_trajectory();
          // One row: what `correction`, estimated on `before`, left of before's true residual.
          const auto add_row = [&](int round, const Trajectory& before,
                                   const PoseCorrection& correction) {
            residuals +=
                env + "," + std::to_string(seed) + "," + std::to_string(round) +
                residual_fields(true_slow_residual(before, truth, correction.spacing), correction) +
                "\n";
          };
          Trajectory rounds_poses = poses;
          int round = 0;
          for (const PoseCorrectionReport& c : corrected.corrections) {
            add_row(++round, rounds_poses, c.correction);
            rounds_poses = c.correction.apply(rounds_poses);
          }
          if (correction_at_truth && !corrected.corrections.empty()) {  // round 0
            PoseCorrectionOptions at_truth = run_correction;
            at_truth.stride = corrected.corrections.front().stride;
            add_row(0, poses,
                    estimate_pose_correction(scans, poses, log.truth, cost_options, white_rotation,
                                             at_truth)
                        .correction);
          }
        }
        for (const PoseCorrectionReport& c : corrected.corrections) {
          const std::array<double, 7> j = signed_errors(c.calibration, log.truth);
          std::fprintf(stderr,
                       "correction %s %d: %.3f %.3f %.3f mm %.4f %.4f %.4f deg %.4f e-3, %d "
                       "evaluations, %.1f s, shift %.2f mm\n",
                       env.c_str(), seed, j[0], j[1], j[2], j[3], j[4], j[5], j[6], c.evaluations,
                       c.seconds, 1e3 * c.rms_shift);
        }
        std::vector<Calibration> results = {corrected.before_correction.result};
        results.insert(results.end(), corrected.round_results.begin(),
                       corrected.round_results.end());
        for (std::size_t k = 0; k < results.size(); ++k) {
          std::snprintf(buf, sizeof buf, "%s,%d,%zu,%s\n", env.c_str(), seed, k,
                        error_fields(signed_errors(results[k], log.truth)).c_str());
          before += buf;
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "%s seed %d: %s\n", env.c_str(), seed, e.what());
        return 1;
      }
      for (const auto& [key, end] : round_ends) {
        std::snprintf(buf, sizeof buf, "%s,%d,%d,%d,%d,%s,%.10g\n", env.c_str(), seed, key.first,
                      key.second, end.evaluations,
                      error_fields(signed_errors(end.best, log.truth)).c_str(), end.best_cost);
        rounds += buf;
      }
      CostFunction cost_function(scans, poses, cost_options, make_opencl_backend(grid));
      const double truth_cost = cost_function.evaluate(log.truth).cost;
      const std::array<double, 7> d = signed_errors(r.result, log.truth);
      std::fprintf(stderr, "signed %s %d: %.3f %.3f %.3f mm %.4f %.4f %.4f deg %.4f e-3\n",
                   env.c_str(), seed, d[0], d[1], d[2], d[3], d[4], d[5], d[6]);
      std::array<double, 7> e;
      for (std::size_t c = 0; c < e.size(); ++c) e[c] = std::abs(d[c]);
      runs.push_back(e);
      for (std::size_t c = 0; c < e.size(); ++c) {
        if (!(e[c] <= bounds[c])) {
          std::fprintf(stderr, "%s seed %d: %s error %.4g exceeds the bound %.4g\n", env.c_str(),
                       seed, kColumns[c], e[c], bounds[c]);
          ++over;
        }
      }
      env_seconds += r.seconds;
      std::snprintf(buf, sizeof buf, "%s,%d,%s,%d,%.2f,%.10g,%.10g\n", env.c_str(), seed,
                    error_fields(e).c_str(), r.evaluations, r.seconds, r.final_cost, truth_cost);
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
  // Options named only where they differ from the study's defaults.
  const auto unless = [](bool is_default, const std::string& text) {
    return is_default ? std::string() : text;
  };
  const std::string radius_note =
      unless(study_options.radius == 0, ", radius " + format_g(study_options.radius) + " m");
  const std::string noise_seed_note =
      unless(noise_seed == 0, " (noise seed " + std::to_string(noise_seed) + ")") +
      unless(highpass == 0,
             " less its slow part (a moving average of std " + format_g(highpass) + " s)") +
      unless(motion_rotation_flag->count() == 0, ", platform roll and pitch amplitude " +
                                                     format_g(motion_rotation_deg) + "° (yaw 4x)") +
      unless(motion_translation == SimOptions{}.motion_translation,
             ", platform translation amplitude " + format_g(motion_translation) + " m");
  const std::string search_note =
      unless(restarts == "auto", ", restarts " + std::to_string(search_restarts_used)) +
      unless(xtol == "auto", ", xtol " + format_g(search_xtol_used)) +
      unless(study_options.min_scan_gap == CostOptions{}.min_scan_gap,
             ", scan gap " + std::to_string(study_options.min_scan_gap));
  const std::string stride_note =
      unless(coarse_stride_factor == 1,
             ", coarse strides x" + std::to_string(coarse_stride_factor)) +
      (refines ? ", then refined on planes (--refine " + refine +
                     std::string(refine_from_truth ? ", from near the truth" : "") +
                     refinement_note(refinement) + ")"
               : ", not refined (--refine " + refine + ")");
  const CostOptions& resolved = study_options;
  const std::string kernel_note =
      !resolved.plane_kernel
          ? ""
          : " (flatness " + format_g(resolved.plane_flatness) +
                unless(resolved.plane_softness == 1,
                       ", softness " + format_g(resolved.plane_softness)) +
                (model.plane_normal_radius == "auto"
                     ? ", normals within 2r under " +
                           format_g(rad2deg(kWideNormalsBelowRotationNoise)) +
                           "° of white rotation noise"
                     : unless(
                           resolved.plane_normal_radius == 0,
                           ", normals within " + format_g(resolved.plane_normal_radius) + " m")) +
                unless(resolved.plane_flatness_radius == 0,
                       ", the flatness test within " + format_g(resolved.plane_flatness_radius) +
                           " m") +
                (planes_coarse ? ", every stage" : ", the last stage") + ")";
  std::snprintf(
      buf, sizeof buf,
      "\nEach cell: rqecal mean (std) / the paper's mean absolute error. %s cost, %s kernel%s, %s "
      "cutoff, schedule %s, sigma %.3g m%s, %s, %d seeds, %.0f s logs, %.2f° beams, pose "
      "noise %.3g m / %.3g°%s, pose smoothing %.2f s, pose correction %d rounds, range smoothing "
      "%.3g°, thinning %zu%s%s, precision %s; %.0f s in all.\n",
      model.cost.c_str(), resolved.plane_kernel ? "plane" : "isotropic", kernel_note.c_str(),
      resolved.taper ? "taper" : "hard", schedule.c_str(), resolved.sigma, radius_note.c_str(),
      fix_scale ? "scale held (6-DoF)" : "all seven parameters", static_cast<int>(seed_ids.size()),
      duration, beam_deg, noise_pos, noise_rot_deg, noise_seed_note.c_str(), smooth,
      correction_rounds, smooth_ranges_deg, thin, stride_note.c_str(), search_note.c_str(),
      model.precision.c_str(), total_seconds);
  md += buf;
  write_text_file(out + ".csv", csv);
  write_text_file(out + ".md", md);
  if (!rounds_csv.empty()) write_text_file(rounds_csv, rounds);
  if (!before_csv.empty()) write_text_file(before_csv, before);
  if (!residual_csv.empty()) write_text_file(residual_csv, residuals);
  std::printf("%s", md.c_str());
  return over > 0 ? 1 : 0;
}

}  // namespace

int main(int argc, char** argv) {
  // Bad options found past parsing (a simulation the environment cannot hold, say) end with
  // their message, not an uncaught exception.
  try {
    return run_study(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "paper_study: %s\n", e.what());
    return 1;
  }
}
