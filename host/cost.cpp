#include "rqecal/cost.hpp"

#include <Eigen/Eigenvalues>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <utility>

#include "rqecal/error.hpp"
#include "rqecal/planes.hpp"

namespace rqecal {
namespace {

// r = radius_stddevs x the largest std deviation of a pair kernel, sqrt(2 sigma^2 + 2 lambda),
// lambda the largest eigenvalue of a point's covariance. One formula, so that a radius derived
// with or without the cloud has the same bits.
double kernel_radius(double radius_stddevs, double sigma, double lambda) {
  return radius_stddevs * std::sqrt(2 * sigma * sigma + 2 * lambda);
}

}  // namespace

CostKind cost_kind_from_name(const std::string& name) {
  if (name == "paper") return CostKind::kPaper;
  if (name == "mean") return CostKind::kMean;
  if (name == "point-mean") return CostKind::kPointMean;
  throw Error("unknown cost '" + name + "' (expected paper, mean or point-mean)");
}

void set_kernel_from_name(const std::string& name, CostOptions* options) {
  if (name == "auto") {
    options->plane_kernel = options->kind == CostKind::kPointMean && options->plane_smear == 0 &&
                            options->pose_sigma_pos == 0 && options->pose_sigma_rot == 0 &&
                            options->range_sigma == 0;
  } else if (name == "plane" || name == "isotropic") {
    options->plane_kernel = name == "plane";
  } else {
    throw Error("unknown kernel '" + name + "' (expected auto, isotropic or plane)");
  }
}

const char* cost_kind_name(CostKind kind) {
  switch (kind) {
    case CostKind::kPaper:
      return "paper";
    case CostKind::kMean:
      return "mean";
    case CostKind::kPointMean:
      return "point-mean";
  }
  return "?";
}

bool CostOptions::IsValid(std::string* why) const {
  auto bad = [why](const std::string& what) {
    if (why) *why = what;
    return false;
  };
  const auto finite_at_least = [](double v, double low) { return v >= low && std::isfinite(v); };
  // Metres: beyond these the Gaussians under- or overflow, and no lidar is that fine or coarse.
  constexpr double kFinest = 1e-6, kCoarsest = 1e4;
  if (!(sigma >= kFinest && sigma <= kCoarsest)) {
    char got[32];
    std::snprintf(got, sizeof got, "%g", sigma);
    return bad(std::string("sigma must be from 1e-06 to 10000 m, got ") + got);
  }
  if (!finite_at_least(radius, 0) || radius > kCoarsest) {
    return bad("radius must be positive and at most 10000 m (or 0: auto)");
  }
  if (!(radius_stddevs > 0) || !std::isfinite(radius_stddevs)) {
    return bad("radius_stddevs must be positive");
  }
  const std::pair<const char*, double> non_negative[] = {
      {"pose_sigma_pos", pose_sigma_pos},
      {"pose_sigma_rot", pose_sigma_rot},
      {"range_sigma", range_sigma},
      {"partner_floor", partner_floor},
      {"plane_smear", plane_smear},
      {"plane_normal_radius", plane_normal_radius},
      {"plane_flatness_radius", plane_flatness_radius}};
  for (const auto& [name, value] : non_negative) {
    if (!finite_at_least(value, 0)) return bad(std::string(name) + " must be finite and >= 0");
  }
  if (plane_kernel && plane_smear > 0) {
    return bad("plane_kernel and plane_smear exclude each other");
  }
  if (plane_kernel && (pose_sigma_pos > 0 || pose_sigma_rot > 0 || range_sigma > 0)) {
    return bad("plane_kernel replaces the points' covariances: no pose or range sigma with it");
  }
  if (!(plane_flatness > 0) || !std::isfinite(plane_flatness)) {
    return bad("plane_flatness must be > 0");
  }
  if (!finite_at_least(plane_softness, 1)) return bad("plane_softness must be >= 1");
  if (!(plane_max_tilt >= 0 && plane_max_tilt <= kPi / 2)) {
    return bad("plane_max_tilt must lie in [0, 90] degrees");
  }
  return true;
}

CostFunction::CostFunction(const LidarLog& log, const Trajectory& trajectory,
                           const CostOptions& options, std::unique_ptr<CostBackend> backend)
    : log_(log),
      trajectory_(trajectory),
      options_(options),
      Q_(pose_covariance(options.pose_sigma_pos, options.pose_sigma_rot)),
      backend_(std::move(backend)) {
  std::string why;
  if (!options_.IsValid(&why)) throw Error("invalid cost options: " + why);
  if (!backend_) throw Error("no cost backend");
  if (trajectory_.empty()) throw Error("no poses");
}

namespace {

void require_overlap(const WorldCloud& cloud, const LidarLog& log, const Trajectory& trajectory,
                     const Calibration& calib) {
  if (cloud.size() > 0) return;
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "no scan lies within the pose time span [%.6f, %.6f] s (scan stamps %.6f to "
                "%.6f s, time offset %.6g s)",
                trajectory.begin_time(), trajectory.end_time(),
                log.num_scans() ? log.stamps.front() : 0.0,
                log.num_scans() ? log.stamps.back() : 0.0, calib.time_offset);
  throw Error(cloud.scans_used == 0 ? buf : "no lidar returns in the scans that overlap the poses");
}

double largest_eigenvalue(const SymMat3& c) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
  solver.computeDirect(from_sym(c), Eigen::EigenvaluesOnly);
  return solver.eigenvalues()(2);
}

}  // namespace

double CostFunction::resolve_radius(const Calibration& reference) {
  if (options_.radius > 0) return radius_ = options_.radius;
  project(log_, trajectory_, reference, Q_, &cloud_, options_.range_sigma);
  require_overlap(cloud_, log_, trajectory_, reference);
  double lambda = 0;
  if (!Q_.isZero(0) || options_.range_sigma > 0) {
    for (const SymMat3& c : cloud_.cov) lambda = std::max(lambda, largest_eigenvalue(c));
  }
  return radius_ = kernel_radius(options_.radius_stddevs, options_.sigma, lambda);
}

void CostFunction::set_default_skin(const Calibration& reference) {
  const double r = radius_ > 0 ? radius_ : resolve_radius(reference);
  const bool grid = options_.device_grid && backend_->has_device_grid();
  set_skin((grid ? kGridSkinPerRadius : kListSkinPerRadius) * r);
  skin_if_sparse_ = grid;
}

KernelSums CostFunction::list_sum() {
  if (!candidates_at_.holds(cloud_, skin_)) {
    radius_pairs(cloud_.p_G, radius_ + std::max(skin_, 0.0), &candidates_);
    candidates_at_.set(cloud_, skin_);
    ++neighbour_searches_;
  }
  return backend_->sum(cloud_, candidates_, kernel_params());
}

KernelParams CostFunction::kernel_params() const {
  // By name, not position: a field added to KernelParams must not shift the others.
  KernelParams p;
  p.radius = radius_;
  p.sigma = options_.sigma;
  p.min_scan_gap = options_.kind == CostKind::kPaper ? 0 : options_.min_scan_gap;
  p.taper = options_.taper;
  p.per_point = options_.kind == CostKind::kPointMean;
  p.partner_floor = options_.partner_floor;
  p.skin = skin_;
  p.metric = options_.plane_kernel;
  return p;
}

double radius_without_pose_noise(double radius, double sigma, double radius_stddevs) {
  return radius > 0 ? radius : kernel_radius(radius_stddevs, sigma, 0);
}

double plane_normal_radius_for(const CostOptions& options, double white_rotation) {
  if (!(white_rotation < kWideNormalsBelowRotationNoise)) return 0;
  return 2 * radius_without_pose_noise(options.radius, options.sigma, options.radius_stddevs);
}

PlaneOptions plane_options(const CostOptions& options) {
  PlaneOptions planes;
  planes.flatness = options.plane_flatness;
  planes.softness = options.plane_softness;
  planes.max_tilt = options.plane_max_tilt;
  return planes;
}

SymMat3 plane_metric(const SurfaceNormal& surface) {
  const Eigen::Vector3d v = std::sqrt(surface.weight) * surface.normal;
  return {v.x(), v.y(), v.z(), 1 - surface.weight, 0, 0};
}

void CostFunction::estimate_planes() {
  PlaneOptions planes = plane_options(options_);
  planes.test_radius = options_.plane_flatness_radius;
  const std::vector<SurfaceNormal> surfaces = plane_normals(
      cloud_.p_G, options_.plane_normal_radius > 0 ? options_.plane_normal_radius : radius_,
      planes);
  const double s2 = options_.plane_smear * options_.plane_smear;
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  plane_cov_.resize(surfaces.size());
  static std::atomic<std::uint64_t> tags{0};  // unique in the process: backends may be shared
  plane_cov_tag_ = ++tags;
  for (std::size_t i = 0; i < surfaces.size(); ++i) {
    const Eigen::Vector3d& n = surfaces[i].normal;
    plane_cov_[i] = options_.plane_kernel
                        ? plane_metric(surfaces[i])
                        : to_sym(surfaces[i].weight * s2 * (I - n * n.transpose()));
  }
}

CostEvaluation CostFunction::evaluate(const Calibration& calib) {
  if (radius_ == 0) resolve_radius(calib);
  const auto start = std::chrono::steady_clock::now();
  project(log_, trajectory_, calib, Q_, &cloud_, options_.range_sigma);
  require_overlap(cloud_, log_, trajectory_, calib);
  if (options_.plane_smear > 0 || options_.plane_kernel) {
    // Scans drop out only at the log's ends (the time offset), so the first scan and the size
    // say whether the points are still the ones the normals were found for.
    if (plane_cov_.size() != cloud_.size() || planes_first_scan_ != cloud_.scan.front()) {
      estimate_planes();
      planes_first_scan_ = cloud_.scan.front();
    }
    if (options_.plane_kernel) {
      cloud_.cov = plane_cov_;
      cloud_.cov_tag = plane_cov_tag_;
    } else {
      for (std::size_t i = 0; i < cloud_.size(); ++i) {
        for (int k = 0; k < 6; ++k) cloud_.cov[i][k] += plane_cov_[i][k];
      }
    }
    cloud_.zero_covariance = false;
  }
  KernelSums sums;
  if (options_.device_grid && backend_->has_device_grid()) {
    sums = backend_->grid_sum(cloud_, kernel_params());
    neighbour_searches_ += sums.searched;
    if (skin_if_sparse_) {
      skin_if_sparse_ = false;
      if (sums.pairs >= kSparsePairsPerPoint * static_cast<double>(cloud_.size())) skin_ = 0;
    }
  } else {
    sums = list_sum();
  }
  const auto stop = std::chrono::steady_clock::now();

  CostEvaluation e;
  e.points = cloud_.size();
  e.pairs = sums.pairs;
  e.scans_used = cloud_.scans_used;
  e.scans_dropped = cloud_.scans_dropped;
  e.sum = sums.pair_sum + sums.self_sum;
  if (options_.kind == CostKind::kPaper) {
    e.cost = -e.sum;
    const double m = static_cast<double>(e.points);
    e.entropy = -std::log((2 * sums.pair_sum + sums.self_sum) / (m * m));
  } else {
    if (sums.pairs == 0 || !(sums.weight_sum > 0)) {
      throw Error("no point pairs within the radius from scans " +
                  std::to_string(options_.min_scan_gap) + " or more apart among the " +
                  std::to_string(cloud_.scans_used) +
                  " scans within the poses' time span: the mean cost is undefined (larger "
                  "radius, smaller gap, or a longer log?)");
    }
    e.cost = -sums.pair_sum / sums.weight_sum;
    e.entropy = -std::log(-e.cost);
  }
  e.radius = radius_;
  e.seconds = std::chrono::duration<double>(stop - start).count();
  return e;
}

}  // namespace rqecal
