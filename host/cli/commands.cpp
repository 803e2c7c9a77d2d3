#include "cli/commands.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "cli/cost_flags.hpp"
#include "cli/plot.hpp"
#include "rqecal/calibrate.hpp"
#include "rqecal/cost.hpp"
#include "rqecal/error.hpp"
#include "rqecal/io.hpp"
#include "rqecal/plane_refinement.hpp"
#include "rqecal/pose_correction.hpp"
#include "rqecal/simulate.hpp"
#include "rqecal/sweep.hpp"

namespace rqecal::cli {
namespace {

using nlohmann::json;

constexpr double kSmoothPoses = 0.2;      // s, calibrate and sweep default
constexpr double kSmoothRangesDeg = 4.0;  // degrees, calibrate and sweep default
// calibrate warns where the poses turn by less than this (largest_turn): x, y, z undetermined.
constexpr double kLeastTurnDeg = 1.0;

std::vector<std::string> split_list(const std::string& text) {
  std::vector<std::string> items;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    const auto b = item.find_first_not_of(" \t"), e = item.find_last_not_of(" \t");
    items.push_back(b == std::string::npos ? "" : item.substr(b, e - b + 1));
  }
  if (!text.empty() && text.back() == ',') items.push_back("");  // getline drops it
  return items;
}

// "x,y,z,roll,pitch,yaw[,scale]" with angles in degrees.
Calibration parse_calibration(const std::string& flag, const std::string& text,
                              bool scale_optional) {
  const std::string expected =
      scale_optional ? "6 or 7 comma-separated numbers x,y,z,roll,pitch,yaw[,scale] (m, deg)"
                     : "7 comma-separated numbers x,y,z,roll,pitch,yaw,scale (m, deg)";
  const auto items = split_list(text);
  if (items.size() != 7 && !(scale_optional && items.size() == 6)) {
    throw Error(flag + ": expected " + expected + ", got " + std::to_string(items.size()) +
                " in '" + text + "'");
  }
  std::array<double, kNumParams> v{0, 0, 0, 0, 0, 0, 1, 0};
  for (std::size_t i = 0; i < items.size(); ++i) {
    double value = 0;
    if (!parse_finite(items[i], &value)) {
      throw Error(flag + ": " + param_name(static_cast<int>(i)) + " '" + items[i] +
                  "' is not a finite number; expected " + expected);
    }
    v[i] = value;
  }
  if (!(v[kScale] > 0)) throw Error(flag + ": scale must be positive");
  // Beyond these the numbers are typos (a scale of 1e-300 collapses the cloud to a point).
  if (!(v[kScale] >= 1e-6 && v[kScale] <= 1e6)) {
    throw Error(flag + ": scale must be from 1e-06 to 1e+06 metres per egomotion unit");
  }
  for (int p = kRoll; p <= kYaw; ++p) {
    if (!(std::abs(v[p]) <= 360)) {
      throw Error(flag + ": " + param_name(p) + " '" + items[p] +
                  "' is more than a turn (degrees, within +-360)");
    }
    v[p] = deg2rad(v[p]);
  }
  return Calibration::from_array(v);
}

// "sigma:radius[:stride]" of --schedule.
KernelStage parse_stage(const std::string& item) {
  const std::string bad =
      "--schedule: expected sigma:radius[:stride] (m, m, a whole number of "
      "returns), positive, got '" +
      item + "'";
  std::vector<std::string> fields;
  std::stringstream in(item);
  for (std::string f; std::getline(in, f, ':');) fields.push_back(f);
  if (fields.size() != 2 && fields.size() != 3) throw Error(bad);
  double v[3] = {0, 0, 1};
  for (std::size_t i = 0; i < fields.size(); ++i) {
    if (!parse_finite(fields[i], &v[i]) || !(v[i] > 0)) throw Error(bad);
  }
  if (v[2] != std::floor(v[2]) || v[2] > 1e6) throw Error(bad);
  KernelStage stage{v[0], v[1], static_cast<std::size_t>(v[2])};
  stage.planes = false;  // a coarse stage (default_coarse_stages)
  return stage;
}

json calibration_json(const Calibration& c) {
  return {{"x", c.x},
          {"y", c.y},
          {"z", c.z},
          {"roll", rad2deg(c.roll)},
          {"pitch", rad2deg(c.pitch)},
          {"yaw", rad2deg(c.yaw)},
          {"scale", c.scale},
          {"time_offset", c.time_offset}};
}

// Flags shared by `cost`, `calibrate` and `sweep`: the inputs, how they are prepared, the
// backend, and the cost model (CostModelFlags).
struct CostFlags : CostModelFlags {
  std::string poses, scans, backend = "opencl", device, neighbours = "grid";
  double smooth_poses = 0;
  double smooth_ranges_deg = 0;
  std::string thin = "1";

  // The cost command defaults to the paper's plain sum; calibrate and sweep to the best-measured
  // pipeline (docs/cost.md): per-point mean cost, smoothed poses and ranges.
  CostFlags(std::string default_cost, double default_smooth_poses, double default_smooth_ranges,
            std::string default_thin = "1", bool allow_auto_precision = false)
      : CostModelFlags(std::move(default_cost), allow_auto_precision),
        smooth_poses(default_smooth_poses),
        smooth_ranges_deg(default_smooth_ranges),
        thin(std::move(default_thin)) {}

  void add(CLI::App* cmd) {
    cmd->add_option("--poses", poses, "Egomotion poses, TUM text: t tx ty tz qx qy qz qw")
        ->required();
    cmd->add_option("--scans", scans,
                    "Lidar scans, one per line: t angle_min angle_increment range_min range_max "
                    "r_0 ... (rad, m)")
        ->required();
    CostModelFlags::add(cmd);
    cmd->add_option(
           "--smooth-poses", smooth_poses,
           "Smooth the poses first: local quartic fit in a Gaussian window of this "
           "std deviation, s (0: off). For white high-rate pose noise; use 0 with precise or "
           "low-rate poses")
        ->check(at_least(0, "a window"))
        ->capture_default_str();
    cmd->add_option("--smooth-ranges-deg", smooth_ranges_deg,
                    "Reduce lidar range noise first: replace each range by a quadratic fit over "
                    "the returns of its scan within this many degrees either side on the same "
                    "surface (ranges within 0.15 m); 0: off")
        ->check(at_least(0, "an angle"))
        ->capture_default_str();
    cmd->add_option("--thin", thin,
                    "Keep every k-th return of each scan, after range smoothing (1: all): about "
                    "k^2 fewer pairs for long logs; coarse --schedule stages thin further. auto: "
                    "the smallest k that leaves at most 300,000 points (bench/RESULTS.md: "
                    "thinning to that cost no accuracy on the simulated logs), and more where "
                    "that leaves over 150 M pairs within the radius at the start (near walls: "
                    "a corridor); calibrate's coarse stages thin from the points' k")
        ->capture_default_str();
    cmd->add_option("--backend", backend, "Cost backend")
        ->check(CLI::IsMember({"cpu", "opencl"}))
        ->capture_default_str();
    cmd->add_option("--neighbours", neighbours,
                    "Neighbour search: grid (on the OpenCL device) or flann (host kd-tree pair "
                    "list; the cpu backend always uses it)")
        ->check(CLI::IsMember({"grid", "flann"}))
        ->capture_default_str();
    cmd->add_option("--device", device,
                    "OpenCL device: P:D indices or part of its name (default: "
                    "$RQECAL_OPENCL_DEVICE, else the first with double precision)");
  }

  CostOptions cost_options(double white_rotation = 0) const {
    CostOptions o = CostModelFlags::cost_options(white_rotation);
    o.device_grid = neighbours == "grid";
    return o;
  }

  // The scans for the cost, read and checked against the poses (check_overlap) at `at`.
  struct Scans {
    LidarLog raw;       // as read
    LidarLog smoothed;  // every return, its range smoothed (--smooth-ranges-deg); empty without
    // --thin, or auto's least stride that leaves at most kAutoThinPoints points: calibrate's
    // coarse stages thin further from it.
    std::size_t point_stride = 1;
    // --thin, or auto's least stride from point_stride on that also leaves at most kAutoThinPairs
    // pairs within the cost's radius at `at` (stride_for_pair_budget): the cost's own.
    std::size_t stride = 1;
    // Every return before thinning: smoothed, or as read without smoothing.
    const LidarLog& all() const { return smoothed.num_scans() > 0 ? smoothed : raw; }
    LidarLog& all() { return smoothed.num_scans() > 0 ? smoothed : raw; }
  };
  // The flags are checked before the file is read.
  Scans read_scans(const Trajectory& trajectory, const CostOptions& options,
                   const Calibration& at) const {
    const std::size_t fixed_stride = thin_stride_flag();
    Scans out;
    out.raw = load_scans(scans);
    check_overlap(trajectory, out.raw, at.time_offset);
    if (smooth_ranges_deg > 0) out.smoothed = out.raw.prepared(deg2rad(smooth_ranges_deg), 1);
    out.point_stride = out.stride =
        fixed_stride > 0 ? fixed_stride
                         : std::max<std::size_t>(
                               1, (out.raw.num_points() + kAutoThinPoints - 1) / kAutoThinPoints);
    if (fixed_stride == 0) {
      out.stride = stride_for_pair_budget(out.all(), trajectory, options, at, kAutoThinPairs,
                                          out.point_stride, [&] { return make(); })
                       .stride;
    }
    return out;
  }
  // The scans as the cost sees them at `at`: ranges smoothed, then thinned (Scans::stride).
  LidarLog load_lidar(const Trajectory& trajectory, const CostOptions& options,
                      const Calibration& at) const {
    Scans s = read_scans(trajectory, options, at);
    if (s.stride > 1) return s.all().thinned(s.stride);
    return std::move(s.all());
  }
  static constexpr std::size_t kAutoThinPoints = 300000;
  static constexpr std::uint64_t kAutoThinPairs = 150000000;

  // --thin as a stride, 0 for auto.
  std::size_t thin_stride_flag() const {
    if (thin == "auto") return 0;
    double k = 0;
    if (!parse_finite(thin, &k) || !(k >= 1) || k != std::floor(k) || k > 1e6) {
      throw Error("--thin: expected auto or a whole number of at least 1, got '" + thin + "'");
    }
    return static_cast<std::size_t>(k);
  }

  // The poses as the cost sees them (smoothed with --smooth-poses), and the cost options for
  // them: --plane-normal-radius auto reads the white rotation noise that smoothing took away,
  // *white_rotation when given (rad, 0 without smoothing). The flags are checked before the file
  // is read. *raw (when given) is the poses as read.
  Trajectory load_poses(CostOptions* options, double* white_rotation = nullptr,
                        Trajectory* raw = nullptr) const {
    cost_options();
    Trajectory trajectory = load_tum_poses(poses);
    double white = 0;
    if (smooth_poses > 0) {
      Trajectory smoothed = smooth_trajectory(trajectory, smooth_poses);
      white = white_rotation_noise(trajectory, smoothed);
      if (raw) *raw = std::move(trajectory);
      trajectory = std::move(smoothed);
    } else if (raw) {
      *raw = trajectory;
    }
    *options = cost_options(white);
    if (white_rotation) *white_rotation = white;
    return trajectory;
  }

  // Fails, naming both files, where no scan stamped t has a pose at t + time_offset (the cost
  // would find no scan to place): the projection's own test, Trajectory::covers.
  void check_overlap(const Trajectory& trajectory, const LidarLog& log, double time_offset) const {
    if (std::any_of(log.stamps.begin(), log.stamps.end(),
                    [&](double t) { return trajectory.covers(t + time_offset); })) {
      return;
    }
    char span[200];
    std::snprintf(span, sizeof span, " (%.6f to %.6f s; time offset %.6g s) overlaps no scan of ",
                  trajectory.begin_time(), trajectory.end_time(), time_offset);
    char stamps[120];
    std::snprintf(stamps, sizeof stamps, " (%.6f to %.6f s): is it the scans' own trajectory?",
                  log.stamps.front(), log.stamps.back());
    throw Error(poses + ": the poses' time span" + span + scans + stamps);
  }

  std::unique_ptr<CostBackend> make() const {
    OpenClOptions cl;
    cl.device = device;
    cl.grid_float = precision == "float";
    if (cl.grid_float && (backend != "opencl" || neighbours != "grid")) {
      throw Error("--precision float is the device grid's (--backend opencl --neighbours grid)");
    }
    return make_backend(backend, cl);
  }
};

void print_json(const json& j) { std::printf("%s\n", j.dump(2).c_str()); }

// Throws where the folder `dir` could not be made or written into (a file of that name, or a
// nearest existing parent this user may not write), so that a long run fails first; the folder
// itself is made only when there is something to put in it.
void check_folder_writable(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::path p = fs::absolute(dir, ec);
  if (fs::exists(p, ec) && !fs::is_directory(p, ec)) {
    throw Error(dir + ": is a file; expected a folder to write in");
  }
  while (!fs::exists(p, ec) && p.has_parent_path() && p.parent_path() != p) p = p.parent_path();
  if (::access(p.c_str(), W_OK) != 0) {
    throw Error(dir + ": cannot write in this folder (" + std::strerror(errno) + ")");
  }
}

}  // namespace

void add_cost_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("cost", "Evaluate the cost of one calibration");
  auto flags = std::make_shared<CostFlags>("paper", 0.0, 0.0);
  auto calib = std::make_shared<std::string>();
  auto time_offset = std::make_shared<double>(0);
  auto as_json = std::make_shared<bool>(false);
  auto repeat = std::make_shared<int>(1);
  flags->add(cmd);
  cmd->add_option("--calib", *calib, "Calibration x,y,z,roll,pitch,yaw,scale (m, deg, m/unit)")
      ->required();
  cmd->add_option("--time-offset", *time_offset,
                  "Time offset, s: a scan stamped t uses the pose at t + offset")
      ->capture_default_str();
  cmd->add_flag("--json", *as_json, "Print one JSON object");
  cmd->add_option("--repeat", *repeat,
                  "Evaluate this many times and report the last one's time beside the first's "
                  "(the first is cold: the device's buffers and first kernel launch); for "
                  "benchmarks, the cost is the same every time")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  cmd->callback([=] {
    Calibration c = parse_calibration("--calib", *calib, false);
    c.time_offset = *time_offset;
    if (!std::isfinite(c.time_offset)) throw Error("--time-offset must be finite");
    CostOptions options;
    const Trajectory trajectory = flags->load_poses(&options);
    const LidarLog log = flags->load_lidar(trajectory, options, c);
    CostFunction cost(log, trajectory, options, flags->make());
    cost.resolve_radius(c);
    const CostEvaluation first = cost.evaluate(c);
    CostEvaluation e = first;
    for (int i = 1; i < *repeat; ++i) e = cost.evaluate(c);
    if (*as_json) {
      print_json({{"points", e.points},
                  {"pairs", e.pairs},
                  {"sum", e.sum},
                  {"cost", e.cost},
                  {"entropy", e.entropy},
                  {"seconds", e.seconds},
                  {"first_seconds", first.seconds},
                  {"evaluations", *repeat},
                  {"radius", e.radius},
                  {"sigma", options.sigma},
                  {"cost_kind", cost_kind_name(options.kind)},
                  {"cutoff", options.taper ? "taper" : "hard"},
                  {"scans_used", e.scans_used},
                  {"scans_dropped", e.scans_dropped},
                  {"backend", cost.backend().name()},
                  {"device", cost.backend().device()},
                  {"precision", flags->precision}});
    } else {
      char repeated[96] = "";
      if (*repeat > 1) {
        std::snprintf(repeated, sizeof repeated, ", evaluation %d; the first took %.4f s", *repeat,
                      first.seconds);
      }
      std::printf(
          "points %zu, pairs %llu within r = %.6g m, scans %zu used, %zu dropped\n"
          "sum %.17g\ncost %.17g\nentropy %.12g nats\n%.4f s on %s (%s)%s\n",
          e.points, static_cast<unsigned long long>(e.pairs), e.radius, e.scans_used,
          e.scans_dropped, e.sum, e.cost, e.entropy, e.seconds, cost.backend().name().c_str(),
          cost.backend().device().c_str(), repeated);
    }
  });
}

void add_calibrate_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("calibrate", "Find the calibration that minimises the cost");
  // Double by default: float's rounding sent one search of nine on the independent simulator
  // to another basin (bench/RESULTS.md, "Float pair maths"); auto opts in.
  auto flags = std::make_shared<CostFlags>("point-mean", kSmoothPoses, kSmoothRangesDeg, "auto",
                                           /*allow_auto_precision=*/true);
  flags->add(cmd);
  struct Args {
    std::string init, estimate = "scale", fix, out, schedule = "auto", correct_poses = "auto";
    std::string coarse_kernel = "isotropic", refine = "auto", restarts = "auto";
    std::string xtol = "auto";
    CalibrateOptions options;
    PlaneRefinementOptions refinement;
    double max_rotation_deg = 20, step_rotation_deg = 2, time_offset = 0, skin = -1;
    bool quiet = false;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--init", a->init,
                  "Initial guess x,y,z,roll,pitch,yaw[,scale] (m, deg; scale defaults to 1)")
      ->required();
  cmd->add_option("--init-time-offset", a->time_offset, "Initial time offset, s")
      ->capture_default_str();
  CLI::Option* estimate_flag =
      cmd->add_option("--estimate", a->estimate,
                      "Besides x, y, z, roll, pitch, yaw, also estimate these, comma-separated: "
                      "scale, time_offset, or none (held at their initial values otherwise)")
          ->capture_default_str();
  cmd->add_option("--fix", a->fix,
                  "Hold these at their initial values, comma-separated: x, y, z, roll, pitch, yaw, "
                  "scale");
  cmd->add_option("--out", a->out, "Write the result as JSON here")->check(a_name());
  cmd->add_option("--max-translation", a->options.max_translation,
                  "Search box half-width for x, y, z, m")
      ->capture_default_str();
  cmd->add_option("--max-rotation-deg", a->max_rotation_deg,
                  "Search box half-width for roll, pitch, yaw, degrees")
      ->capture_default_str();
  cmd->add_option("--max-scale-change", a->options.max_scale_change,
                  "Search box half-width for the scale, relative")
      ->capture_default_str();
  cmd->add_option("--max-time-offset", a->options.max_time_offset,
                  "Search box half-width for the time offset, s")
      ->capture_default_str();
  cmd->add_option("--step-translation", a->options.step_translation, "Initial step, m")
      ->capture_default_str();
  cmd->add_option("--step-rotation-deg", a->step_rotation_deg, "Initial step, degrees")
      ->capture_default_str();
  cmd->add_option("--max-evals", a->options.max_evaluations, "Most cost evaluations")
      ->capture_default_str();
  cmd->add_option(
         "--restarts", a->restarts,
         "Further search rounds from the best point, each with half the step. auto: "
         "none where the result is refined on planes (--refine), which moves it past "
         "what they polish (0.70x the evaluations over the study, bench/RESULTS.md), else 2")
      ->capture_default_str();
  std::ostringstream coarse_xtol;
  coarse_xtol << kCoarseStageXtol;
  cmd->add_option("--xtol", a->xtol,
                  "The final stage stops when a step moves every parameter less than this "
                  "fraction of its initial step. auto: " +
                      coarse_xtol.str() +
                      ", as the auto schedule's coarse stages, where the result is refined on "
                      "planes (0.84x the evaluations, bench/RESULTS.md), else 0.01")
      ->capture_default_str();
  cmd->add_option(
         "--skin", a->skin,
         "Neighbour skin, m: the device grid (cells of radius + skin) or the FLANN pair "
         "list (pairs within radius + skin) is kept while no point moved more than "
         "skin/2, exactly, with the same result bits (in float, --precision, the last bits "
         "follow the corner of the grid's build) (default: for the grid radius / 10 on "
         "sparse clouds, under 40 pairs per point, 1.4x faster per evaluation while kept, though "
         "BOBYQA's steps rarely keep it, and none on denser ones, where it costs more than it "
         "saves; radius / 2 for FLANN; 0: search every evaluation)")
      ->check(at_least(0, "a skin"));
  cmd->add_option("--schedule", a->schedule,
                  "Coarse kernels searched first, each from the previous result: "
                  "sigma:radius[:stride],... in m, e.g. 0.2:0.6:4,0.1:0.3:2 (then "
                  "--sigma/--radius); stride k keeps every k-th of the returns --thin leaves "
                  "(auto: its cap on the points). auto: 4x and 2x --sigma on every 8th and 4th; "
                  "none: --sigma only")
      ->capture_default_str();
  cmd->add_option("--coarse-kernel", a->coarse_kernel,
                  "The coarse stages' kernel: isotropic, or plane where --kernel gives the last "
                  "stage the plane kernel (its normals found anew at each stage)")
      ->check(CLI::IsMember({"isotropic", "plane"}))
      ->capture_default_str();
  cmd->add_option(
         "--correct-poses", a->correct_poses,
         "Rounds of slow pose-noise correction after the search: the pose rotations are "
         "corrected with the lidar (a prior from the white rotation noise that --smooth-poses "
         "took away, nodes every 0.25 s), then the final search is repeated on them "
         "(docs/cost.md). "
         "auto: 1 with --smooth-poses, else 0")
      ->capture_default_str();
  cmd->add_option("--refine", a->refine,
                  "After the search: planes refines the calibration together with the "
                  "trajectory on the scene's planar patches (Gauss-Newton on the returns' "
                  "distances across them, the raw poses as measurements; needs --smooth-poses; "
                  "holds the time offset); none keeps the search's result; auto: planes with "
                  "--smooth-poses, keeping the search's result where too few returns lie on "
                  "planes. On the simulated logs it takes z about 2x nearer the truth and the "
                  "tilt to a third (docs/cost.md, \"Refining on planes\")")
      ->check(CLI::IsMember({"auto", "none", "planes"}))
      ->capture_default_str();
  cmd->add_option("--refine-grids", a->refinement.voxel_grids,
                  "The refinement's voxel grids, placed apart: each return lies on a patch of "
                  "each, weighed equally. More grids average out where the voxels fall; the "
                  "refinement's time grows with them")
      ->check(CLI::Range(1, 16))
      ->capture_default_str();
  cmd->add_option("--refine-flatness", a->refinement.patch_flatness,
                  "The refinement's patches: voxels whose returns lie within this of a plane (m, "
                  "the smallest principal std; halved up to twice until they do)")
      ->check(CLI::Range(0.001, 1.0))
      ->capture_default_str();
  cmd->add_option("--refine-patch", a->refinement.patch_size,
                  "The refinement's largest patch: the voxels' edge before halving, m")
      ->check(CLI::Range(0.05, 20.0))
      ->capture_default_str();
  cmd->add_option("--refine-trim", a->refinement.patch_trim,
                  "The refinement's patches leave out returns farther from their plane than "
                  "this many robust stds (1.4826 x the median distance), twice: another "
                  "surface's returns in a voxel that passed as flat (0: none)")
      ->check(CLI::Range(0.0, 100.0))
      ->capture_default_str();
  cmd->add_option("--refine-first-flatness", a->refinement.first_round_flatness,
                  "The refinement's first association round finds its patches flat within this "
                  "(m; never below --refine-flatness, which the later rounds use). 0.1 pulls in "
                  "a tilt left a degree or two off where "
                  "the walls are all parallel (a corridor: 1.6 -> 0.1 deg), at a small cost "
                  "elsewhere (docs/cost.md, \"Harder worlds\")")
      ->check(CLI::Range(0.001, 1.0))
      ->capture_default_str();
  cmd->add_option("--refine-rounds", a->refinement.association_rounds,
                  "The refinement's association rounds: its patches are found again on the "
                  "refined cloud in each round after the first (3 Gauss-Newton steps each)")
      ->check(CLI::Range(1, 20))
      ->capture_default_str();
  cmd->add_flag("--quiet", a->quiet, "No progress on stderr");
  cmd->callback([=] {
    if (a->refine == "planes" && !(flags->smooth_poses > 0)) {
      throw Error(
          "--refine planes needs --smooth-poses: it weighs the poses by the noise "
          "smoothing takes away");
    }
    CalibrateOptions options = a->options;
    options.initial = parse_calibration("--init", a->init, true);
    const bool refine = refines_on_planes(a->refine, flags->smooth_poses);
    options.restarts = search_restarts(a->restarts, refine);
    options.xtol = search_xtol(a->xtol, refine);
    options.initial.time_offset = a->time_offset;
    options.max_rotation = deg2rad(a->max_rotation_deg);
    options.step_rotation = deg2rad(a->step_rotation_deg);
    const std::vector<std::string> estimated = a->estimate.empty() || a->estimate == "none"
                                                   ? std::vector<std::string>{}
                                                   : split_list(a->estimate);
    for (const std::string& name : estimated) {
      if (name != "scale" && name != "time_offset") {
        throw Error("--estimate: unknown parameter '" + name + "' (expected scale, time_offset)");
      }
      options.free[param_index(name)] = true;
    }
    // Only a parameter the user named in both (--fix scale alone holds the default's scale).
    const bool estimate_named = estimate_flag->count() > 0;
    for (const std::string& name :
         a->fix.empty() ? std::vector<std::string>{} : split_list(a->fix)) {
      const int p = param_index(name);
      if (p < 0 || p > kScale) {
        throw Error("--fix: unknown parameter '" + name +
                    "' (expected x, y, z, roll, pitch, yaw, scale)");
      }
      if (estimate_named &&
          std::find(estimated.begin(), estimated.end(), name) != estimated.end()) {
        throw Error("--fix " + name + " contradicts --estimate " + a->estimate +
                    ": a parameter is either estimated or held");
      }
      options.free[p] = false;
    }
    std::string why;
    if (!options.IsValid(&why)) throw Error(why);
    if (!a->out.empty()) check_writable(a->out);  // fail now, not after the search
    std::vector<KernelStage> stages;
    if (a->schedule == "auto") {
      stages = default_coarse_stages(flags->options.sigma, flags->options.radius);
    } else if (a->schedule != "none" && !a->schedule.empty()) {
      for (const std::string& item : split_list(a->schedule)) stages.push_back(parse_stage(item));
    }
    for (KernelStage& stage : stages) stage.planes = a->coarse_kernel == "plane";
    const int correction_rounds =
        parse_auto_count("--correct-poses", a->correct_poses,
                         flags->smooth_poses > 0 ? kDefaultPoseCorrectionRounds : 0);
    CostOptions cost_options;
    double white_rotation = 0;
    // The refinement reads the returns and poses as recorded.
    Trajectory raw_trajectory;
    const Trajectory trajectory =
        flags->load_poses(&cost_options, &white_rotation, refine ? &raw_trajectory : nullptr);
    const CostFlags::Scans scans = flags->read_scans(trajectory, cost_options, options.initial);
    // Warnings go to stderr even with --quiet, and into the result.
    std::vector<std::string> warnings;
    if (const double turn = rad2deg(largest_turn(trajectory));
        turn < kLeastTurnDeg && (options.free[kX] || options.free[kY] || options.free[kZ])) {
      char buf[256];
      std::snprintf(buf, sizeof buf,
                    "the poses turn by at most %.2g deg over the log: where the platform does "
                    "not turn, the lidar's position leaves the cloud's shape as it is, so x, y "
                    "and z are not determined by this log (--fix x,y,z holds them)",
                    turn);
      warnings.emplace_back(buf);
    }
    for (const std::string& w : warnings) std::fprintf(stderr, "rqecal: warning: %s\n", w.c_str());
    if (!a->quiet) {
      options.progress = [](const CalibrationProgress& p) {
        if (p.evaluation % 20 == 0) {
          std::fprintf(stderr, "  stage %d  evaluation %4d  round %d  cost %.10g  best %.10g\n",
                       p.stage, p.evaluation, p.round, p.cost, p.best_cost);
        }
      };
    }
    // The coarse stages only move the start of the last one, the search with the user's kernel.
    // They thin from the point cap's stride (--schedule's strides multiply it); the last may thin
    // further, to the pair budget of --thin auto.
    std::vector<KernelStage> all_stages = stages;
    for (KernelStage& stage : all_stages) stage.stride *= scans.point_stride;
    KernelStage last{cost_options.sigma, cost_options.radius, scans.stride};
    last.skin = a->skin;
    all_stages.push_back(last);
    const std::string precision_requested = flags->precision;
    const bool grid = flags->backend == "opencl" && flags->neighbours == "grid";
    flags->precision =
        flags->grid_float(grid, scans.all(), trajectory, options, cost_options, all_stages)
            ? "float"
            : "double";
    const CorrectedCalibrationReport corrected = calibrate_correcting_poses(
        scans.all(), trajectory, cost_options, all_stages, options, [&] { return flags->make(); },
        correction_rounds, white_rotation, PoseCorrectionOptions{});
    const CalibrationReport& r = corrected.calibration;
    Calibration result = r.result;
    json refinement = {{"method", refine ? "planes" : "none"}, {"requested", a->refine}};
    const std::optional<PlaneRefinementReport> refined_report = refine_or_keep(
        a->refine, flags->smooth_poses,
        [&] {
          return refine_on_planes(
              scans.raw, raw_trajectory, trajectory, r.result, options.free, a->refinement,
              association_from(scans.all(), flags->smooth_ranges_deg, a->refinement));
        },
        [&](const Error& e) {
          refinement["method"] = "none";
          refinement["skipped"] = e.what();
        });
    if (refined_report) {
      const PlaneRefinementReport& refined = *refined_report;
      result = refined.result;
      refinement["before"] = calibration_json(r.result);
      refinement["voxel_grids"] = a->refinement.voxel_grids;
      refinement["patch_size_m"] = a->refinement.patch_size;
      refinement["patch_flatness_m"] = a->refinement.patch_flatness;
      refinement["patch_trim"] = a->refinement.patch_trim;
      refinement["first_round_flatness_m"] = a->refinement.flatness_in_round(0);
      refinement["association_rounds"] = a->refinement.association_rounds;
      refinement["patches"] = refined.patches;
      refinement["returns"] = refined.returns;
      refinement["returns_on_patches"] = refined.returns_on_patches;
      refinement["returns_gated"] = refined.returns_gated;
      refinement["range_noise_m"] = refined.range_noise;
      refinement["rms_residual_m"] = refined.rms_residual;
      refinement["solver_iterations"] = refined.solver_iterations;
      refinement["seconds"] = refined.seconds;
    }
    json correction = {{"rounds", corrected.corrections.size()},
                       {"searches_again", corrected.round_results.size()},
                       {"white_rotation_noise_deg", rad2deg(white_rotation)}};
    if (!corrected.corrections.empty()) {
      const PoseCorrectionReport& last_correction = corrected.corrections.back();
      correction["prior_std_deg"] = rad2deg(last_correction.prior_std);
      correction["stride"] = last_correction.stride;
      correction["rms_shift_m"] = last_correction.rms_shift;
      correction["correction_rms_deg"] = last_correction.correction.rms_deg();
      double seconds = 0;
      for (const PoseCorrectionReport& c : corrected.corrections) seconds += c.seconds;
      correction["seconds"] = seconds;
      correction["before"] = calibration_json(corrected.before_correction.result);
    }
    const double radius = r.radius;
    const std::unique_ptr<CostBackend> backend = flags->make();
    json schedule = json::array();
    for (const KernelStage& stage : stages) {
      schedule.push_back({stage.sigma, stage.radius, stage.stride});
    }

    std::vector<std::string> fixed;
    for (int p = 0; p < kNumParams; ++p) {
      if (!options.free[p]) fixed.push_back(param_name(p));
    }
    const Eigen::Matrix4d T = result.T_C_L().matrix();
    json matrix = json::array();
    for (int i = 0; i < 4; ++i) matrix.push_back({T(i, 0), T(i, 1), T(i, 2), T(i, 3)});
    const Eigen::Quaterniond q(result.R_C_L());
    const json out = {
        {"calibration", calibration_json(result)},
        {"T_C_L", matrix},
        {"quaternion_xyzw", {q.x(), q.y(), q.z(), q.w()}},
        {"initial", calibration_json(r.initial)},
        {"initial_cost", r.initial_cost},
        {"final_cost", r.final_cost},
        {"evaluations", r.evaluations},
        {"rounds", r.rounds},
        {"restarts", options.restarts},
        {"xtol", options.xtol},
        {"seconds", r.seconds},
        {"seconds_in_cost", r.seconds_in_cost},
        {"termination", r.termination},
        {"converged", r.converged},
        {"fixed", fixed},
        {"backend", backend->name()},
        {"device", backend->device()},
        {"precision", flags->precision},
        {"precision_requested", precision_requested},
        {"points", r.final_evaluation.points},
        {"pairs", r.final_evaluation.pairs},
        {"scans_used", r.final_evaluation.scans_used},
        {"scans_dropped", r.final_evaluation.scans_dropped},
        {"radius", radius},
        {"sigma", cost_options.sigma},
        {"cost_kind", cost_kind_name(cost_options.kind)},
        {"cutoff", cost_options.taper ? "taper" : "hard"},
        {"kernel", cost_options.plane_kernel ? "plane" : "isotropic"},
        {"coarse_kernel", cost_options.plane_kernel ? a->coarse_kernel : "isotropic"},
        {"plane_flatness", cost_options.plane_flatness},
        {"plane_normal_radius",
         cost_options.plane_normal_radius > 0 ? cost_options.plane_normal_radius : radius},
        {"plane_normal_radius_requested", flags->plane_normal_radius},
        {"plane_flatness_radius", cost_options.plane_flatness_radius},
        {"min_scan_gap", cost_options.min_scan_gap},
        {"pose_sigma_pos", cost_options.pose_sigma_pos},
        {"pose_sigma_rot_deg", flags->pose_sigma_rot_deg},
        {"smooth_poses", flags->smooth_poses},
        {"smooth_ranges_deg", flags->smooth_ranges_deg},
        {"thin", scans.stride},
        {"thin_coarse_base", scans.point_stride},
        {"schedule", schedule},
        {"pose_correction", correction},
        {"refinement", refinement},
        {"neighbour_searches", r.neighbour_searches},
        {"warnings", warnings}};
    if (!a->out.empty()) write_text_file(a->out, out.dump(2) + "\n");

    const Calibration& c = result;
    std::printf(
        "calibration (T_C_L, lidar in the egomotion frame):\n"
        "  x %.4f m  y %.4f m  z %.4f m\n"
        "  roll %.3f deg  pitch %.3f deg  yaw %.3f deg\n"
        "  scale %.5f  time offset %.4f s\n"
        "%s\n"
        "%zu points, %llu pairs, r = %.4g m, %zu scans (%zu dropped), %s on %s, %s\n",
        c.x, c.y, c.z, rad2deg(c.roll), rad2deg(c.pitch), rad2deg(c.yaw), c.scale, c.time_offset,
        r.BriefReport().c_str(), r.final_evaluation.points,
        static_cast<unsigned long long>(r.final_evaluation.pairs), radius,
        r.final_evaluation.scans_used, r.final_evaluation.scans_dropped, backend->name().c_str(),
        backend->device().c_str(), flags->precision.c_str());
    if (scans.stride > 1) {
      std::printf("thinned: 1 return in %zu of each scan%s (--thin 1 keeps all)\n", scans.stride,
                  scans.stride > scans.point_stride ? ", to the pair budget of --thin auto" : "");
    }
    if (!corrected.corrections.empty()) {
      std::printf(
          "poses corrected: %zu rounds, white rotation noise %.3g deg, correction rms %.3g "
          "deg, points moved %.3g mm rms%s (--correct-poses 0: off)\n",
          corrected.corrections.size(), rad2deg(white_rotation),
          corrected.corrections.back().correction.rms_deg(),
          1e3 * corrected.corrections.back().rms_shift,
          corrected.round_results.empty() ? ", too little to search again" : "");
    }
    if (refined_report) {
      std::printf("refined on %zu planar patches (%zu of %zu returns), range noise %.1f mm\n",
                  refined_report->patches, refined_report->returns_on_patches,
                  refined_report->returns, 1e3 * refined_report->range_noise);
    } else if (refinement.contains("skipped")) {
      std::printf(
          "not refined: %s%s\n", refinement["skipped"].get<std::string>().c_str(),
          options.restarts < CalibrateOptions{}.restarts || options.xtol > CalibrateOptions{}.xtol
              ? " (the search stopped early, as for a refinement: --restarts 2 --xtol "
                "0.01 may take z nearer)"
              : "");
    }
    if (!a->out.empty()) std::printf("wrote %s\n", a->out.c_str());
  });
}

void add_sweep_command(CLI::App& app) {
  auto* cmd = app.add_subcommand(
      "sweep", "The cost along each parameter with the others held: CSV and a PNG plot");
  auto flags = std::make_shared<CostFlags>("point-mean", kSmoothPoses, kSmoothRangesDeg);
  flags->add(cmd);
  struct Args {
    std::string calib, out, only;
    double time_offset = 0, rotation_deg = 5;
    SweepOptions options;
  };
  auto a = std::make_shared<Args>();
  cmd->add_option("--calib", a->calib,
                  "Centre of the sweep x,y,z,roll,pitch,yaw,scale (m, deg), e.g. the truth")
      ->required();
  cmd->add_option("--time-offset", a->time_offset, "Time offset at the centre, s")
      ->capture_default_str();
  cmd->add_option("--out", a->out, "Output folder: sweep.csv and sweep.png")
      ->required()
      ->check(a_name());
  cmd->add_option("--steps", a->options.steps, "Samples per parameter")->capture_default_str();
  cmd->add_option("--span-translation", a->options.translation, "Half-width for x, y, z, m")
      ->capture_default_str();
  cmd->add_option("--span-rotation-deg", a->rotation_deg, "Half-width for the angles, deg")
      ->capture_default_str();
  cmd->add_option("--span-scale", a->options.scale, "Half-width for the scale, relative")
      ->capture_default_str();
  cmd->add_option("--params", a->only,
                  "Only these, comma-separated (default: x,y,z,roll,pitch,yaw,scale)");
  cmd->callback([=] {
    Calibration centre = parse_calibration("--calib", a->calib, false);
    centre.time_offset = a->time_offset;
    SweepOptions options = a->options;
    options.rotation = deg2rad(a->rotation_deg);
    if (!a->only.empty()) {
      options.params.fill(false);
      for (const std::string& name : split_list(a->only)) {
        const int p = param_index(name);
        if (p < 0) throw Error("--params: unknown parameter '" + name + "'");
        options.params[p] = true;
      }
    }
    std::string why;
    if (!options.IsValid(&why)) throw Error(why);
    require_gnuplot();
    check_folder_writable(a->out);
    CostOptions cost_options;
    const Trajectory trajectory = flags->load_poses(&cost_options);
    const LidarLog log = flags->load_lidar(trajectory, cost_options, centre);
    CostFunction cost(log, trajectory, cost_options, flags->make());
    const auto samples = sweep(cost, centre, options);
    // The folder only once there is something to write in it.
    std::error_code ec;
    std::filesystem::create_directories(a->out, ec);
    if (ec) throw Error(a->out + ": cannot create the output folder: " + ec.message());

    // offset in display units: mm, degrees, percent, milliseconds
    auto display = [](int p, double offset) {
      return p <= kZ       ? 1000 * offset
             : p <= kYaw   ? rad2deg(offset)
             : p == kScale ? 100 * offset
                           : 1000 * offset;
    };
    static const char* kUnits[] = {"mm", "mm", "mm", "deg", "deg", "deg", "%", "ms"};
    std::string csv = "parameter,offset,offset_display,unit,cost,pairs\n";
    char line[256];
    for (const SweepSample& s : samples) {
      std::snprintf(line, sizeof line, "%s,%.17g,%.9g,%s,%.17g,%llu\n", param_name(s.param),
                    s.offset, display(s.param, s.offset), kUnits[s.param], s.cost,
                    static_cast<unsigned long long>(s.pairs));
      csv += line;
    }
    const std::string csv_path = a->out + "/sweep.csv", png_path = a->out + "/sweep.png";
    write_text_file(csv_path, csv);
    std::vector<std::string> swept;
    for (int p = 0; p < kNumParams; ++p) {
      if (options.params[p]) swept.push_back(param_name(p));
    }
    char title[160];
    std::snprintf(title, sizeof title, "rqecal sweep: %s cost, sigma %.3g m, r %.3g m",
                  cost_kind_name(cost_options.kind), cost_options.sigma, cost.radius());
    plot_sweep(csv_path, png_path, title, swept);
    // Where each parameter's sweep is lowest, relative to the centre.
    for (int p = 0; p < kNumParams; ++p) {
      const SweepSample* best = nullptr;
      for (const SweepSample& s : samples) {
        if (s.param == p && (!best || s.cost < best->cost)) best = &s;
      }
      if (best) {
        std::printf("%-11s minimum at %+9.3f %s\n", param_name(p), display(p, best->offset),
                    kUnits[p]);
      }
    }
    std::printf("wrote %s and %s\n", csv_path.c_str(), png_path.c_str());
  });
}

void add_devices_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("devices", "List the OpenCL platforms and devices");
  cmd->callback([] {
    const auto devices = list_opencl_devices();
    if (devices.empty()) {
      throw Error("no OpenCL platform or device found (install pocl-opencl-icd for the CPU)");
    }
    for (const auto& d : devices) {
      std::printf("%d:%d  %-4s %s  [%s]  %u compute units, %.1f GiB, double precision: %s\n",
                  d.platform, d.device, d.type.c_str(), d.device_name.c_str(),
                  d.platform_name.c_str(), d.compute_units,
                  static_cast<double>(d.global_memory) / (1024.0 * 1024.0 * 1024.0),
                  d.double_precision ? "yes" : "no");
    }
  });
}

void add_simulate_command(CLI::App& app) {
  auto* cmd = app.add_subcommand("simulate", "Simulate a lidar and egomotion log");
  auto o = std::make_shared<SimOptions>();
  auto out = std::make_shared<std::string>();
  auto truth = std::make_shared<std::string>();
  auto fov_deg = std::make_shared<double>(240), beam_deg = std::make_shared<double>(0.25);
  auto rot_noise_deg = std::make_shared<double>(1), init_rot_deg = std::make_shared<double>(5);
  auto time_offset = std::make_shared<double>(0);
  cmd->add_option("--env", o->env, "Environment")
      ->check(CLI::IsMember(sim_environments()))
      ->capture_default_str();
  cmd->add_option("--seed", o->seed, "Random seed")->capture_default_str();
  cmd->add_option("--noise-seed", o->noise_seed,
                  "Seed of the range and pose noise only (0: --seed); another value keeps the "
                  "trajectory and draws new noise")
      ->capture_default_str();
  cmd->add_option("--duration", o->duration, "Log length, s")->capture_default_str();
  cmd->add_option("--out", *out, "Output folder (poses.txt, scans.txt, truth.json)")
      ->required()
      ->check(a_name());
  cmd->add_option("--truth", *truth, "True calibration x,y,z,roll,pitch,yaw,scale (m, deg)");
  cmd->add_option("--time-offset", *time_offset, "True time offset, s")->capture_default_str();
  cmd->add_option("--lidar-rate", o->lidar_rate, "Scans per second, Hz")->capture_default_str();
  cmd->add_option("--fov-deg", *fov_deg, "Field of view, degrees")->capture_default_str();
  cmd->add_option("--beam-deg", *beam_deg, "Angle between beams, degrees")->capture_default_str();
  cmd->add_option("--range-max", o->range_max, "Maximum range, m")->capture_default_str();
  cmd->add_option("--range-noise", o->range_noise, "Range noise std deviation, m")
      ->capture_default_str();
  cmd->add_option("--pose-rate", o->pose_rate, "Poses per second, Hz")->capture_default_str();
  cmd->add_option("--pose-noise-pos", o->pose_noise_pos, "Pose position noise, m")
      ->capture_default_str();
  cmd->add_option("--pose-noise-rot-deg", *rot_noise_deg, "Pose rotation noise, degrees")
      ->capture_default_str();
  cmd->add_option("--init-translation", o->init_translation,
                  "Initial-guess perturbation per axis, m")
      ->capture_default_str();
  cmd->add_option("--init-rotation-deg", *init_rot_deg,
                  "Initial-guess perturbation per axis, degrees")
      ->capture_default_str();
  cmd->add_option("--init-scale", o->init_scale, "Initial-guess scale perturbation, relative")
      ->capture_default_str();
  auto motion_rotation_deg = std::make_shared<double>(rad2deg(SimOptions{}.motion_rotation));
  const CLI::Option* motion_rotation_flag =
      cmd->add_option("--motion-rotation-deg", *motion_rotation_deg,
                      "The platform's roll and pitch amplitude, degrees (yaw: 4x)")
          ->check(CLI::Range(0.0, 45.0))
          ->capture_default_str();
  cmd->add_option("--motion-translation", o->motion_translation,
                  "The platform's translation amplitude per axis, m (z: a third)")
      ->capture_default_str();
  cmd->callback([=] {
    SimOptions options = *o;
    // Only when given: the default's radians are not its degrees' round trip.
    if (motion_rotation_flag->count() > 0) options.motion_rotation = deg2rad(*motion_rotation_deg);
    if (!truth->empty()) options.truth = parse_calibration("--truth", *truth, false);
    options.truth.time_offset = *time_offset;
    options.field_of_view = deg2rad(*fov_deg);
    options.beam_step = deg2rad(*beam_deg);
    options.pose_noise_rot = deg2rad(*rot_noise_deg);
    options.init_rotation = deg2rad(*init_rot_deg);
    check_folder_writable(*out);
    const SimLog log = simulate(options);
    const std::string dir = *out;
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (ec) throw Error(dir + ": cannot create the output folder: " + ec.message());
    write_tum_poses(dir + "/poses.txt", log.poses);
    write_scans(dir + "/scans.txt", log.scans);
    const json truth_json = {{"calibration", calibration_json(log.truth)},
                             {"initial", calibration_json(log.initial)},
                             {"env", options.env},
                             {"seed", options.seed},
                             {"noise_seed", options.noise_seed_used()},
                             {"duration", options.duration},
                             {"motion",
                              {{"rotation_deg", rad2deg(options.motion_rotation)},
                               {"translation", options.motion_translation}}},
                             {"lidar",
                              {{"rate_hz", options.lidar_rate},
                               {"fov_deg", *fov_deg},
                               {"beam_deg", *beam_deg},
                               {"range_max", options.range_max},
                               {"range_noise", options.range_noise}}},
                             {"poses",
                              {{"rate_hz", options.pose_rate},
                               {"noise_pos", options.pose_noise_pos},
                               {"noise_rot_deg", *rot_noise_deg}}}};
    write_text_file(dir + "/truth.json", truth_json.dump(2) + "\n");
    std::printf("wrote %s/poses.txt (%zu poses), scans.txt (%zu scans), truth.json\n", dir.c_str(),
                log.poses.size(), log.scans.size());
  });
}

}  // namespace rqecal::cli
