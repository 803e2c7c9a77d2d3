#include "cli/cost_flags.hpp"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "rqecal/error.hpp"

namespace rqecal::cli {

bool parse_finite(const std::string& text, double* value) {
  // Decimal only, as the input files take numbers (std::stod would take hex too).
  if (text.find_first_of("xX") != std::string::npos) return false;
  // strtod, not stod: a number too small for a double (1e-400) is 0 here, not an error; one too
  // large (1e400) is not finite.
  char* end = nullptr;
  errno = 0;
  *value = std::strtod(text.c_str(), &end);
  const auto used = static_cast<std::size_t>(end - text.c_str());
  if (errno == ERANGE && std::abs(*value) > 1) return false;
  return used > 0 && used == text.size() && std::isfinite(*value);
}

CLI::Validator a_name() {
  return CLI::Validator(
      [](std::string& v) { return v.empty() ? std::string("expected a name, got none") : ""; }, "");
}

std::string format_g(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%g", v);
  return text;
}

bool refines_on_planes(const std::string& mode, double smooth_poses) {
  return mode == "planes" || (mode == "auto" && smooth_poses > 0);
}

int parse_auto_count(const std::string& name, const std::string& flag, int automatic) {
  if (flag == "auto") return automatic;
  double k = 0;
  if (!parse_finite(flag, &k) || !(k >= 0) || k != std::floor(k) || k > 100) {
    throw Error(name + ": expected auto or a whole number from 0 to 100, got '" + flag + "'");
  }
  return static_cast<int>(k);
}

int search_restarts(const std::string& flag, bool refines) {
  return parse_auto_count("--restarts", flag, refines ? 0 : CalibrateOptions{}.restarts);
}

double search_xtol(const std::string& flag, bool refines) {
  if (flag == "auto") return refines ? kCoarseStageXtol : CalibrateOptions{}.xtol;
  double x = 0;
  if (!parse_finite(flag, &x) || !(x > 0)) {
    throw Error("--xtol: expected auto or a positive fraction of the initial steps, got '" + flag +
                "'");
  }
  return x;
}

const LidarLog* association_from(const LidarLog& smoothed, double smooth_ranges_deg,
                                 const PlaneRefinementOptions& refinement) {
  return smooth_ranges_deg > 0 && deg2rad(smooth_ranges_deg) == refinement.association_half_angle
             ? &smoothed
             : nullptr;
}

std::optional<PlaneRefinementReport> refine_or_keep(
    const std::string& mode, double smooth_poses,
    const std::function<PlaneRefinementReport()>& refine,
    const std::function<void(const Error&)>& skipped) {
  if (!refines_on_planes(mode, smooth_poses)) return std::nullopt;
  try {
    return refine();
  } catch (const Error& e) {
    if (mode == "planes") throw;
    skipped(e);
    return std::nullopt;
  }
}

CLI::Validator at_least(double low, const std::string& what, bool or_auto) {
  return CLI::Validator(
      [=](std::string& v) {
        double x = 0;
        return (or_auto && v == "auto") || (parse_finite(v, &x) && x >= low)
                   ? std::string()
                   : "expected " + what + " of at least " + format_g(low) + ", got " + v;
      },
      "");
}

void CostModelFlags::add(CLI::App* cmd) {
  cmd->add_option("--cost", cost,
                  "paper: the paper's sum over all pairs i <= j; mean: the mean Gaussian over "
                  "pairs from scans --min-scan-gap or more apart (no density bias); "
                  "point-mean: each point's mean over its partners, averaged (docs/cost.md)")
      ->check(CLI::IsMember({"paper", "mean", "point-mean"}))
      ->capture_default_str();
  cmd->add_option("--min-scan-gap", options.min_scan_gap,
                  "With the mean costs: pairs only between scans at least this many scans apart")
      ->capture_default_str();
  cmd->add_option("--cutoff", cutoff,
                  "hard: pairs count fully up to the radius; taper: weighted by "
                  "(1 - d^2/r^2)^2, so the cost has no steps as pairs cross the radius; auto: "
                  "taper for the mean costs, hard for the paper's")
      ->check(CLI::IsMember({"auto", "hard", "taper"}))
      ->capture_default_str();
  cmd->add_option("--kernel", kernel,
                  "plane: a return whose neighbours lie on a plane (--plane-flatness) counts "
                  "only its distance across it, the normal found at the first evaluation (in "
                  "calibrate, of its final stage) and held; isotropic: the full distance; "
                  "auto: plane for the point-mean cost without --pose-sigma-*, --range-sigma "
                  "or --plane-smear, isotropic otherwise (docs/cost.md)")
      ->check(CLI::IsMember({"auto", "isotropic", "plane"}))
      ->capture_default_str();
  cmd->add_option("--sigma", options.sigma, "Kernel standard deviation, m")->capture_default_str();
  cmd->add_option("--radius", options.radius,
                  "Neighbour radius, m (default, or 0: 3 x the largest standard deviation of a "
                  "pair kernel, sqrt(2 sigma^2 + 2 max lambda(Sigma_i)))");
  cmd->add_option("--pose-sigma-pos", options.pose_sigma_pos,
                  "Pose position standard deviation, egomotion units")
      ->capture_default_str();
  cmd->add_option("--pose-sigma-rot-deg", pose_sigma_rot_deg,
                  "Pose rotation standard deviation, degrees")
      ->capture_default_str();
  cmd->add_option("--partner-floor", options.partner_floor,
                  "point-mean: a point with partner weight W (its taper weights' sum) counts "
                  "W / (W + floor) and adds its Gaussians over W + floor, so points gaining or "
                  "losing their first partner move the cost smoothly (0: each counts 1; at most "
                  "1000, beyond which every point's weight is its floor's)")
      ->check(CLI::Range(0.0, 1000.0))
      ->capture_default_str();
  cmd->add_option("--plane-smear", options.plane_smear,
                  "Research: add this in-plane std deviation (m) along each point's surface "
                  "(calibrate: in the last stage), its normal from its partners at the first "
                  "evaluation; it takes the room's kernel bias out and hurts Plane City "
                  "(docs/cost.md)")
      ->capture_default_str();
  cmd->add_option("--plane-flatness", options.plane_flatness,
                  "The plane kernel (or smear) only where the least principal variance of a "
                  "return's neighbours is at most this fraction of the middle one (1: wherever "
                  "they do not lie on a line)")
      ->capture_default_str();
  cmd->add_option("--plane-softness", options.plane_softness,
                  "Research: ramp the flatness test from --plane-flatness / this to "
                  "--plane-flatness x this, blending the plane kernel into the isotropic one "
                  "(1: a step)")
      ->check(at_least(1, "a number"))
      ->capture_default_str();
  cmd->add_option("--plane-max-tilt-deg", plane_max_tilt_deg,
                  "Research: --plane-smear only where the normal is within this many degrees "
                  "of vertical (floors and ceilings)")
      ->capture_default_str();
  cmd->add_option("--plane-normal-radius", plane_normal_radius,
                  "Find the plane kernel's normals from the neighbours within this radius, m "
                  "(0: the kernel's radius). auto: twice the kernel's radius where the white "
                  "rotation noise that --smooth-poses takes away is under " +
                      format_g(rad2deg(kWideNormalsBelowRotationNoise)) +
                      " deg (or the poses are not smoothed), else the kernel's: wider normals "
                      "keep range noise from deciding which returns are planes, and cost z "
                      "under noisier poses (docs/cost.md)")
      ->check(at_least(0, "auto or a radius", /*or_auto=*/true))
      ->capture_default_str();
  cmd->add_option("--plane-flatness-radius", options.plane_flatness_radius,
                  "Research: which returns count as planes (--plane-flatness) from the "
                  "neighbours within this radius, m, the normal still from "
                  "--plane-normal-radius (0: the same radius)")
      ->check(at_least(0, "a radius"))
      ->capture_default_str();
  cmd->add_option("--range-sigma", options.range_sigma,
                  "Lidar range noise std deviation, m, added to each point's covariance along "
                  "its beam")
      ->capture_default_str();
  cmd->add_option(
         "--precision", precision,
         "The device grid's pair arithmetic: double, or float (coordinates relative "
         "to the grid's corner, rounded to the cloud's extent x 2^-24, so clouds up "
         "to 1 km; the sums still exact integers; the cost within 1e-7 relative of "
         "double's, 1.15-1.6x faster; bench/RESULTS.md)" +
             std::string(auto_precision
                             ? "; auto: float where the search's cloud spans at most 1 km, else "
                               "double (1.4x faster over the paper study; it moves the mean "
                               "errors about as much as a 1 mm shift of the world frame moves "
                               "double's)"
                             : ""))
      ->check(CLI::IsMember(auto_precision ? std::vector<std::string>{"auto", "double", "float"}
                                           : std::vector<std::string>{"double", "float"}))
      ->capture_default_str();
}

CostOptions CostModelFlags::cost_options(double white_rotation) const {
  CostOptions o = options;
  o.plane_normal_radius =
      plane_normal_radius == "auto" ? 0 : std::stod(plane_normal_radius);  // checked by add()
  o.pose_sigma_rot = deg2rad(pose_sigma_rot_deg);
  o.plane_max_tilt = deg2rad(plane_max_tilt_deg);
  o.kind = cost_kind_from_name(cost);
  o.taper = cutoff == "taper" || (cutoff == "auto" && o.kind != CostKind::kPaper);
  set_kernel_from_name(kernel, &o);
  std::string why;
  if (!o.IsValid(&why)) throw Error(why);
  if (plane_normal_radius == "auto")
    o.plane_normal_radius = plane_normal_radius_for(o, white_rotation);
  return o;
}

bool CostModelFlags::grid_float(bool grid, const LidarLog& log, const Trajectory& trajectory,
                                const CalibrateOptions& calibrate,
                                const CostOptions& cost_options,
                                const std::vector<KernelStage>& stages) const {
  if (precision == "auto") {
    return grid && float_grid_fits(log, trajectory, calibrate, cost_options, stages);
  }
  return precision == "float";
}

}  // namespace rqecal::cli
