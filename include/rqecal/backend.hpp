#pragma once
// A backend evaluates the Gaussian pair sum of the Renyi quadratic entropy over a world cloud.
// The plain C++ double-precision backend is the reference; the OpenCL engine must agree with it.
#include <cstdint>
#include <memory>
#include <string>

#include "rqecal/cloud.hpp"
#include "rqecal/neighbours.hpp"

namespace rqecal {

// What a backend sums: pairs within `radius`, Gaussians of width `sigma`, and only pairs whose
// scans are at least `min_scan_gap` apart (0 keeps every pair and adds the self terms). With
// `taper`, each pair's Gaussian is weighted by w = (1 - d^2 / r^2)^2, which falls smoothly to 0 at
// the radius, so that the sum does not jump as pairs cross it.
struct KernelParams {
  double radius = 0;  // m
  double sigma = 0;   // m
  std::uint32_t min_scan_gap = 0;
  bool taper = false;
  // Per-point mean: each point's weighted mean of its partners' Gaussians, summed over points.
  bool per_point = false;
  // Per-point mean: a point with partner weight W (sum of its w) adds S / (W + floor) to the sum
  // and W / (W + floor) to the count, S its weighted Gaussians. So a point that gains or loses
  // its first partner moves the cost smoothly, not by a step (0: S / W and 1).
  double partner_floor = 0;
  // m. A device grid built with cells of radius + skin finds every pair within the radius until
  // some point has moved more than skin / 2, so it is kept until then (0: rebuilt every time).
  double skin = 0;
  // The plane kernel: the points' cov holds a metric M = n n^T + w I each, not a covariance, as
  // (n_x, n_y, n_z, w, 0, 0), and a pair's term is exp(-d^T (M_i + M_j) d / (8 sigma^2)) in units
  // of the isotropic peak. M = I (n = 0, w = 1) for every point gives the isotropic kernel;
  // n a unit normal and w = 0 measures only the distance across the plane.
  bool metric = false;
};

struct KernelSums {
  double pair_sum = 0;      // sum over counted pairs i < j of w_ij N(x_i - x_j; S_ij)
  double self_sum = 0;      // sum over points of N(0; S_ii); 0 when min_scan_gap > 0
  double weight_sum = 0;    // sum of w_ij over counted pairs (= pairs without a taper)
  std::uint64_t pairs = 0;  // counted pairs: |x_i - x_j| <= radius, scans min_scan_gap apart
  bool searched = false;    // a device grid was built for this sum (not kept from before)
  // With per_point, pair_sum is the sum of the points' means and weight_sum the number of points
  // with a partner (with partner_floor, the sums of S / (W + floor) and W / (W + floor)).
};

class CostBackend {
 public:
  virtual ~CostBackend() = default;
  virtual std::string name() const = 0;
  virtual std::string device() const = 0;
  // S_ij = Sigma_i + Sigma_j + 2 sigma^2 I, w_ij = 1 or the taper,  N(d; S) = exp(-d^T S^-1 d / 2)
  // / sqrt((2 pi)^3 det S). Candidates farther apart than `radius` are skipped, so a list built
  // with a skin is exact.
  virtual KernelSums sum(const WorldCloud& cloud, const PairList& candidates,
                         const KernelParams& params) = 0;

  // Backends that find the pairs themselves (the OpenCL engine, with a grid on the device) say so
  // and sum over every pair within `radius` with no pair list from the host.
  virtual bool has_device_grid() const { return false; }
  virtual KernelSums grid_sum(const WorldCloud& cloud, const KernelParams& params);
};

std::unique_ptr<CostBackend> make_cpu_backend();

struct OpenClOptions {
  // Device selection: "" takes the first device that supports double precision; otherwise
  // "P:D" (platform and device indices) or a case-insensitive part of the device name. The
  // environment variable RQECAL_OPENCL_DEVICE is read when this is empty.
  std::string device;
  int work_group_size = 128;
  // The device grid's cells are of edge (radius + skin) / reach, so partners lie within `reach`
  // cells: 1 or 2, or 0 to let the grid choose by how crowded its cells are. Same sums either way.
  int grid_cell_reach = 0;
  // The device grid's pair maths in float (coordinates relative to the grid's corner), its sums
  // still exact integers; double otherwise. Not the CPU reference's bits.
  bool grid_float = false;
};
// m: the longest cloud a float grid takes. Float rounds a coordinate to the cloud's extent x
// 2^-24; along 1 km that moved the per-point mean by 4 % of what a 0.1 mm step moves it (20 % at
// 4 km, 0.3 % at 100 m; bench/RESULTS.md).
constexpr double kGridFloatMaxExtent = 1000;
std::unique_ptr<CostBackend> make_opencl_backend(const OpenClOptions& options = {});

// "cpu" or "opencl".
std::unique_ptr<CostBackend> make_backend(const std::string& name,
                                          const OpenClOptions& opencl = {});

struct OpenClDeviceInfo {
  int platform = 0;
  int device = 0;
  std::string platform_name;
  std::string device_name;
  std::string type;  // "CPU", "GPU", ...
  bool double_precision = false;
  unsigned compute_units = 0;
  std::uint64_t global_memory = 0;  // bytes
};
std::vector<OpenClDeviceInfo> list_opencl_devices();

}  // namespace rqecal
