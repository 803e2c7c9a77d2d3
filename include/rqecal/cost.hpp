#pragma once
// The calibration cost: the negative Gaussian pair sum of the Renyi quadratic entropy (Lambert et
// al., MFI 2016) of the world cloud, over pairs i <= j (self terms included) within a radius r.
//   paper: cost = -sum_{i<=j, |x_i - x_j| <= r} N(x_i - x_j; Sigma_i + Sigma_j + 2 sigma^2 I)
//          entropy H = -log((2 sum_{i<j} N + sum_i N_ii) / M^2)   [nats], M = number of points
//   mean:  cost = -(sum of N over the pairs within r whose scans are >= min_scan_gap apart) /
//          (their number); entropy H = -log(-cost). The mean takes away the sum's reward for
//          point density, which biases the paper's minimum (docs/cost.md).
//   point-mean: cost = -(mean over points with a partner of each point's mean N over its
//          partners, the pairs of mean), so that densely sampled points do not outweigh the rest;
//          with partner_floor F a point's mean is over W + F and it counts W / (W + F).
//   With taper, every N is weighted by w = (1 - d^2 / r^2)^2 and the means are weighted means.
#include <memory>
#include <string>

#include "rqecal/backend.hpp"
#include "rqecal/calibration.hpp"
#include "rqecal/cloud.hpp"
#include "rqecal/lidar.hpp"
#include "rqecal/planes.hpp"
#include "rqecal/trajectory.hpp"

namespace rqecal {

enum class CostKind { kPaper, kMean, kPointMean };

// "paper", "mean" or "point-mean"; throws rqecal::Error otherwise.
CostKind cost_kind_from_name(const std::string& name);
const char* cost_kind_name(CostKind kind);

struct CostOptions;
// Sets options->plane_kernel from "isotropic", "plane" or "auto": the plane kernel for the
// point-mean cost without pose or range covariances or a plane smear (what calibrate measured
// best, docs/cost.md), else the isotropic kernel. Throws rqecal::Error on another name.
void set_kernel_from_name(const std::string& name, CostOptions* options);

struct CostOptions {
  CostKind kind = CostKind::kPaper;
  std::uint32_t min_scan_gap = 20;  // mean: pairs from scans at least this many scans apart
  double sigma = 0.05;              // isotropic kernel standard deviation, m
  double radius = 0;                // neighbour radius r, m; 0 derives it (below)
  double radius_stddevs = 3;  // derived r = radius_stddevs * largest pair-kernel std deviation
  double pose_sigma_pos = 0;  // pose position std deviation, egomotion units
  double pose_sigma_rot = 0;  // pose rotation std deviation, radians
  double range_sigma = 0;     // lidar range noise std deviation, m, added along each beam
  // Weight each pair by (1 - d^2 / r^2)^2 (mean: a weighted mean), so the cost is smooth where
  // pairs cross the radius instead of a staircase.
  bool taper = false;
  // Where the neighbour pairs come from: true lets a backend that can (OpenCL) search them on the
  // device with a uniform grid; false, or a backend that cannot, uses the host's FLANN pair list.
  bool device_grid = true;
  // point-mean: each point adds S / (W + partner_floor) and counts W / (W + partner_floor), W its
  // partners' taper weights, so a point gaining or losing its first partner moves the cost
  // smoothly instead of by a step (0: every point with a partner counts 1, and the search stops
  // in the steps; docs/cost.md, "The point-mean's steps").
  double partner_floor = 1;
  // Research: > 0 adds plane_smear^2 (I - n n^T) to each point's covariance, n the point's
  // surface normal (the least principal axis of its partners within the radius at the first
  // evaluation, held in the world), so that the kernel measures distance across the surface
  // more than along it (m).
  double plane_smear = 0;
  // The plane kernel. A point on a plane (normal n as for plane_smear) counts only the distance
  // across it, (n . d)^2 in place of |d|^2 (KernelParams::metric), with no change of
  // normalisation (the smear's det S makes a smeared pair ~100x smaller than an unsmeared one).
  // Other points keep |d|^2. A kernel along the surfaces rewards scan lines packed closer on a
  // wall, which biased the room's pitch and z (docs/cost.md, "The plane kernel"). Not with pose
  // or range covariances, nor with plane_smear. Off here; calibrate's "auto" turns it on.
  bool plane_kernel = false;
  // The plane kernel (or the smear) only for points whose partners lie on a plane: the least
  // principal variance at most this fraction of the middle one (posts, edges and corners keep
  // the isotropic kernel). 1: wherever they do not lie on a line, which cost the independent
  // simulator's yard of boxes and posts (docs/cost.md, "The plane kernel").
  double plane_flatness = 0.1;
  // Research: the flatness test as a ramp over [flatness / softness, flatness * softness],
  // the plane's metric blended into the isotropic one (PlaneOptions::softness; 1: a step).
  double plane_softness = 1;
  // The normals from neighbours within this radius (m; 0: the kernel's radius). calibrate's
  // auto sets it from the poses' white rotation noise (plane_normal_radius_for).
  double plane_normal_radius = 0;
  // Research: which returns count as planes (the flatness test) from neighbours within this
  // radius, the normal's direction still from plane_normal_radius (m; 0: the same radius).
  double plane_flatness_radius = 0;
  // Research: smear only points whose normal is within this angle of the world's vertical (rad;
  // floors and ceilings), pi / 2: any.
  double plane_max_tilt = kPi / 2;
  bool IsValid(std::string* why) const;
};

// `radius` where set (> 0), else the radius CostFunction derives for kernel width `sigma`
// without pose covariance: radius_stddevs * sqrt(2) * sigma.
double radius_without_pose_noise(double radius, double sigma, double radius_stddevs);

// The plane kernel's normal radius for poses whose white rotation noise (per pose and axis, rad;
// what smoothing took away, 0 unsmoothed) is `white_rotation`: twice the kernel's radius below
// kWideNormalsBelowRotationNoise, else 0 (the kernel's). Wider normals keep range noise from
// deciding which returns count as planes, which floors the error where the poses are precise;
// under noisier poses they cost z (docs/cost.md, "The normals' radius from the pose noise").
constexpr double kWideNormalsBelowRotationNoise = deg2rad(0.6);
double plane_normal_radius_for(const CostOptions& options, double white_rotation);

// The normals' options that `options` gives (flatness, softness, tilt).
PlaneOptions plane_options(const CostOptions& options);
// The plane kernel's metric a n n^T + (1 - a) I of one surface as the covariance slots hold it
// (KernelParams::metric): (sqrt(a) n, 1 - a, 0, 0).
SymMat3 plane_metric(const SurfaceNormal& surface);

struct CostEvaluation {
  std::size_t points = 0;
  std::uint64_t pairs = 0;  // pairs i < j within r (mean: those counted)
  std::size_t scans_used = 0;
  std::size_t scans_dropped = 0;
  double sum = 0;      // sum over i <= j, self terms included (mean: over the counted pairs)
  double cost = 0;     // -sum
  double entropy = 0;  // nats
  double radius = 0;   // m
  double seconds = 0;  // projection + neighbours + pair sum
};

class CostFunction {
 public:
  CostFunction(const LidarLog& log, const Trajectory& trajectory, const CostOptions& options,
               std::unique_ptr<CostBackend> backend);

  // The derived radius, sqrt(2 sigma^2 + 2 max_i lambda_max(Sigma_i)) * radius_stddevs, taken at
  // `reference` and then held; an explicit options.radius wins. Called by the first evaluate()
  // when not called before.
  double resolve_radius(const Calibration& reference);
  double radius() const { return radius_; }

  // Candidate pairs (FLANN) or the device grid are searched within radius + skin and reused while
  // no point has moved more than skin / 2 since, which keeps the cost exact. 0 searches at every
  // evaluation.
  void set_skin(double skin) {
    skin_ = skin;
    skin_if_sparse_ = false;
  }
  // The default skin for a search, resolving the radius at `reference` first: half the radius for
  // the host's pair list; a tenth of it for the device grid while the cloud is sparse (fewer than
  // kSparsePairsPerPoint pairs per point at the first evaluation), where keeping the grid saves
  // the host's build (1.4-1.6x), and none on denser clouds, where the skin's wider cells cost
  // more candidates than the build saves (bench/RESULTS.md). The device's sums are exact, so the
  // skin never changes the bits.
  void set_default_skin(const Calibration& reference);
  static constexpr double kSparsePairsPerPoint = 40;
  static constexpr double kListSkinPerRadius = 0.5;  // the default skins, in radii
  static constexpr double kGridSkinPerRadius = 0.1;
  std::size_t neighbour_searches() const { return neighbour_searches_; }

  CostEvaluation evaluate(const Calibration& calib);

  const CostOptions& options() const { return options_; }
  CostBackend& backend() { return *backend_; }
  const WorldCloud& cloud() const { return cloud_; }

 private:
  KernelSums list_sum();  // over the FLANN pair list, with the skin
  // plane_smear or plane_kernel: plane_cov_ from the normals of the cloud as it is.
  void estimate_planes();
  KernelParams kernel_params() const;

  const LidarLog& log_;
  const Trajectory& trajectory_;
  CostOptions options_;
  Matrix6d Q_;
  std::unique_ptr<CostBackend> backend_;
  double radius_ = 0;
  double skin_ = 0;
  bool skin_if_sparse_ = false;  // drop skin_ after the first evaluation if the cloud is dense
  WorldCloud cloud_;
  PairList candidates_;
  SkinAnchor candidates_at_;  // where the points were at the last search
  std::size_t neighbour_searches_ = 0;
  // Held for a stage: each point's metric (plane_kernel) or its smear, added to its covariance.
  std::vector<SymMat3> plane_cov_;
  std::uint64_t plane_cov_tag_ = 0;      // WorldCloud::cov_tag of the plane kernel's metric
  std::uint32_t planes_first_scan_ = 0;  // the scan of the first point they were found for
};

}  // namespace rqecal
