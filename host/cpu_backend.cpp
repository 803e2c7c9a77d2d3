// The reference backend: a plain double-precision loop, the oracle for the OpenCL engine.
#include <cmath>

#include "rqecal/backend.hpp"
#include "rqecal/error.hpp"

namespace rqecal {
namespace {

constexpr double kTwoPiCubed = 248.05021344239853;  // (2 pi)^3

// N(d; S) for S = A + B + s2 I, from the adjugate: d^T S^-1 d = d^T adj(S) d / det S.
double gaussian(const Eigen::Vector3d& d, const SymMat3& A, const SymMat3& B, double s2) {
  const double xx = A[0] + B[0] + s2, xy = A[1] + B[1], xz = A[2] + B[2];
  const double yy = A[3] + B[3] + s2, yz = A[4] + B[4], zz = A[5] + B[5] + s2;
  const double c_xx = yy * zz - yz * yz, c_xy = xz * yz - xy * zz, c_xz = xy * yz - xz * yy;
  const double c_yy = xx * zz - xz * xz, c_yz = xy * xz - xx * yz, c_zz = xx * yy - xy * xy;
  const double det = xx * c_xx + xy * c_xy + xz * c_xz;
  const double quad = d.x() * (c_xx * d.x() + c_xy * d.y() + c_xz * d.z()) +
                      d.y() * (c_xy * d.x() + c_yy * d.y() + c_yz * d.z()) +
                      d.z() * (c_xz * d.x() + c_yz * d.y() + c_zz * d.z());
  return std::exp(-0.5 * quad / det) / std::sqrt(kTwoPiCubed * det);
}

// KernelParams::metric: exp(-d^T (A + B) d / (2 s2)) N(0; s2 I), A and B the points' metrics
// n n^T + w I, held as (n_x, n_y, n_z, w).
double metric_gaussian(const Eigen::Vector3d& d, const SymMat3& A, const SymMat3& B, double s2) {
  const double across_a = Eigen::Vector3d(A[0], A[1], A[2]).dot(d);
  const double across_b = Eigen::Vector3d(B[0], B[1], B[2]).dot(d);
  const double quad = across_a * across_a + across_b * across_b + (A[3] + B[3]) * d.squaredNorm();
  return std::exp(-0.25 * quad / s2) / std::sqrt(kTwoPiCubed * s2 * s2 * s2);
}

std::uint32_t scan_gap(const WorldCloud& cloud, std::uint32_t i, std::uint32_t j) {
  return cloud.scan[i] > cloud.scan[j] ? cloud.scan[i] - cloud.scan[j]
                                       : cloud.scan[j] - cloud.scan[i];
}

class CpuBackend final : public CostBackend {
 public:
  std::string name() const override { return "cpu"; }
  std::string device() const override { return "host (reference, double, 1 thread)"; }

  KernelSums sum(const WorldCloud& cloud, const PairList& candidates,
                 const KernelParams& params) override {
    cloud.check_consistent();
    const double s2 = 2 * params.sigma * params.sigma;
    const double r2 = params.radius * params.radius;
    KernelSums sums;
    std::vector<double> point_sum, point_weight;  // per_point: each point's partners
    if (params.per_point) {
      point_sum.assign(cloud.size(), 0.0);
      point_weight.assign(cloud.size(), 0.0);
    }
    for (std::size_t n = 0; n < candidates.size(); ++n) {
      const std::uint32_t i = candidates.first[n], j = candidates.second[n];
      const Eigen::Vector3d d = cloud.p_G[i] - cloud.p_G[j];
      const double d2 = d.squaredNorm();
      if (d2 > r2 || scan_gap(cloud, i, j) < params.min_scan_gap) continue;
      const double w = params.taper ? (1 - d2 / r2) * (1 - d2 / r2) : 1.0;
      const double g = w * (params.metric ? metric_gaussian(d, cloud.cov[i], cloud.cov[j], s2)
                                          : gaussian(d, cloud.cov[i], cloud.cov[j], s2));
      ++sums.pairs;
      if (params.per_point) {
        point_sum[i] += g;
        point_sum[j] += g;
        point_weight[i] += w;
        point_weight[j] += w;
      } else {
        sums.pair_sum += g;
        sums.weight_sum += w;
      }
    }
    for (std::size_t i = 0; params.per_point && i < cloud.size(); ++i) {
      if (!(point_weight[i] > 0)) continue;
      const double floored = point_weight[i] + params.partner_floor;
      sums.pair_sum += point_sum[i] / floored;
      sums.weight_sum += point_weight[i] / floored;
    }
    for (std::size_t i = 0; params.min_scan_gap == 0 && i < cloud.size(); ++i) {
      const SymMat3& c = params.metric ? SymMat3{0, 0, 0, 0, 0, 0} : cloud.cov[i];
      sums.self_sum += gaussian(Eigen::Vector3d::Zero(), c, c, s2);
    }
    return sums;
  }
};

}  // namespace

KernelSums CostBackend::grid_sum(const WorldCloud&, const KernelParams&) {
  throw Error("backend '" + name() + "' has no device-side neighbour search");
}

std::unique_ptr<CostBackend> make_cpu_backend() { return std::make_unique<CpuBackend>(); }

std::unique_ptr<CostBackend> make_backend(const std::string& name, const OpenClOptions& opencl) {
  if (name == "cpu") return make_cpu_backend();
  if (name == "opencl") return make_opencl_backend(opencl);
  throw Error("unknown backend '" + name + "' (expected cpu or opencl)");
}

}  // namespace rqecal
