#include "rqecal/pose_correction.hpp"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlopt.hpp>

#include "parallel.hpp"
#include "rqecal/cloud.hpp"
#include "rqecal/error.hpp"
#include "rqecal/geometry.hpp"
#include "rqecal/neighbours.hpp"
#include "rqecal/planes.hpp"

namespace rqecal {

bool PoseCorrectionOptions::IsValid(std::string* why) const {
  auto fail = [why](const std::string& m) {
    if (why) *why = m;
    return false;
  };
  if (!(node_spacing > 0) || !std::isfinite(node_spacing)) return fail("node_spacing must be > 0");
  if (!(data_weight > 0) || !std::isfinite(data_weight)) return fail("data_weight must be > 0");
  if (!(prior_factor > 0) || !std::isfinite(prior_factor)) return fail("prior_factor must be > 0");
  if (!(max_pairs >= 1)) return fail("max_pairs must be at least 1");
  if (!(min_shift >= 0)) return fail("min_shift must not be negative");
  if (max_evaluations < 1) return fail("max_evaluations must be at least 1");
  if (!(position_noise >= 0)) return fail("position_noise must not be negative");
  if (position_axes != 2 && position_axes != 3) return fail("position_axes must be 2 or 3");
  return true;
}

namespace {

// The left Jacobian of SO(3): Exp(theta + d) = Exp(J_l(theta) d) Exp(theta) to first order.
Eigen::Matrix3d left_jacobian(const Eigen::Vector3d& theta) {
  const double phi = theta.norm();
  const Eigen::Matrix3d K = skew(theta);
  if (phi < 1e-6) return Eigen::Matrix3d::Identity() + 0.5 * K + K * K / 6;
  return Eigen::Matrix3d::Identity() + (1 - std::cos(phi)) / (phi * phi) * K +
         (phi - std::sin(phi)) / (phi * phi * phi) * K * K;
}

// The least-squares fit of the node values by sum_k c_k basis_k (one 3-vector per node each),
// subtracted.
void subtract_fit(const std::vector<std::vector<Eigen::Vector3d>>& basis,
                  std::vector<Eigen::Vector3d>* values) {
  const std::size_t m = basis.size(), n = values->size();
  Eigen::MatrixXd A(3 * n, m);
  Eigen::VectorXd y(3 * n);
  for (std::size_t i = 0; i < n; ++i) {
    y.segment<3>(3 * i) = (*values)[i];
    for (std::size_t k = 0; k < m; ++k) A.block<3, 1>(3 * i, k) = basis[k][i];
  }
  const Eigen::VectorXd c = A.colPivHouseholderQr().solve(y);
  const Eigen::VectorXd r = y - A * c;
  for (std::size_t i = 0; i < n; ++i) (*values)[i] = r.segment<3>(3 * i);
}

// PoseCorrectionOptions::project_out_calibration.
void project_out_calibration(const Trajectory& trajectory, PoseCorrection* c) {
  const std::size_t n = c->theta.size();
  std::vector<Eigen::Matrix3d> R(n);
  std::vector<Eigen::Vector3d> t(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double stamp = std::clamp(c->t0 + static_cast<double>(i) * c->spacing,
                                    trajectory.begin_time(), trajectory.end_time());
    Eigen::Quaterniond q;
    trajectory.interpolate(stamp, &q, &t[i]);
    R[i] = q.toRotationMatrix();
  }
  std::vector<std::vector<Eigen::Vector3d>> rotation_basis(3, std::vector<Eigen::Vector3d>(n));
  for (int k = 0; k < 3; ++k) {
    for (std::size_t i = 0; i < n; ++i) rotation_basis[k][i] = R[i].col(k);
  }
  subtract_fit(rotation_basis, &c->theta);
  if (c->delta.empty()) return;
  std::vector<std::vector<Eigen::Vector3d>> position_basis = rotation_basis;
  for (int k = 0; k < 3; ++k) {
    position_basis.emplace_back(n, Eigen::Vector3d::Unit(k));
  }
  position_basis.push_back(t);
  subtract_fit(position_basis, &c->delta);
}

}  // namespace

// The calibration parameters free in a joint correction (x ... scale), and their units in u: about
// the search's final error, so that L-BFGS starts with steps of a sensible size.
constexpr std::size_t kJointParams = 7;
constexpr std::array<double, kJointParams> kCalibrationUnit = {0.01,  0.01,  0.01, 0.005,
                                                               0.005, 0.005, 0.005};

// Pairs come from a FLANN list within radius + skin, kept while no point moved more than skin / 2
// (exact: each pair is tested against the radius).
class PoseCorrectionObjective::Impl {
 public:
  Impl(const LidarLog& log, const Trajectory& trajectory, const Calibration& calib,
       const CostOptions& cost_options, PoseCorrection nodes, double prior_std,
       double position_prior_std, int position_axes, bool joint_calibration)
      : log_(log),
        trajectory_(trajectory),
        calib_(calib),
        gap_(cost_options.min_scan_gap),
        sigma_(cost_options.sigma),
        floor_(cost_options.partner_floor),
        plane_kernel_(cost_options.plane_kernel),
        nodes_(std::move(nodes)),
        prior_std_(prior_std),
        position_prior_std_(position_prior_std),
        position_axes_(position_prior_std > 0 ? position_axes : 0),
        joint_(joint_calibration) {
    if (position_axes_ > 0) nodes_.delta.assign(nodes_.theta.size(), Eigen::Vector3d::Zero());
    radius_ = radius_without_pose_noise(cost_options.radius, sigma_, cost_options.radius_stddevs);
    skin_ = 0.25 * radius_;
    planes_ = plane_options(cost_options);
  }

  // u: three rotation coordinates per node, then position_axes_ position ones per node, then
  // (joint_) the calibration's seven in units of kCalibrationUnit.
  std::size_t prior_size() const {
    return (3 + static_cast<std::size_t>(position_axes_)) * nodes_.theta.size();
  }
  std::size_t size() const { return prior_size() + (joint_ ? kJointParams : 0); }
  const double* position_part(const double* u) const { return u + 3 * nodes_.theta.size(); }

  Calibration calibration(const double* u) const {
    if (!joint_) return calib_;
    std::array<double, kNumParams> v = calib_.to_array();
    for (std::size_t k = 0; k < kJointParams; ++k) {
      v[k] += kCalibrationUnit[k] * u[prior_size() + k];
    }
    return Calibration::from_array(v);
  }

  PoseCorrection correction(const double* u) const {
    PoseCorrection c = nodes_;
    for (std::size_t n = 0; n < c.theta.size(); ++n) {
      c.theta[n] = prior_std_ * Eigen::Vector3d(u[3 * n], u[3 * n + 1], u[3 * n + 2]);
    }
    const double* v = position_part(u);
    for (std::size_t n = 0; n < c.delta.size(); ++n) {
      for (int k = 0; k < position_axes_; ++k) {
        c.delta[n][k] = position_prior_std_ * v[position_axes_ * n + k];
      }
    }
    return c;
  }

  // kappa is set by the first call: data_weight * P / |C| at u.
  double operator()(const double* u, double* grad, double data_weight) {
    const PoseCorrection c = correction(u);
    const Calibration calib = calibration(u);
    const Trajectory corrected = c.apply(trajectory_);
    project(log_, corrected, calib, Matrix6d::Zero(), &cloud_);
    if (plane_kernel_ && metric_.empty()) find_planes();
    if (!anchor_.holds(cloud_, skin_)) search_pairs();
    std::size_t points = 0;
    const double cost = point_mean(grad ? &point_gradient_ : nullptr, &points);
    if (points == 0) throw Error("pose correction: no point has a partner within the radius");
    if (kappa_ == 0) kappa_ = data_weight * static_cast<double>(cloud_.size()) / std::abs(cost);
    double f = kappa_ * cost;
    for (std::size_t k = 0; k < prior_size(); ++k) f += 0.5 * u[k] * u[k];
    if (grad) {
      for (std::size_t k = 0; k < size(); ++k) grad[k] = k < prior_size() ? u[k] : 0.0;
      // p = s t + Exp(theta) R q, so dp/dtheta = -[p - s t]x J_l(theta), J_l the left Jacobian
      // of SO(3), and dC/dtheta = J_l^T ((p - s t) x dC/dp).
      std::vector<Eigen::Vector3d> origin(log_.num_scans(), Eigen::Vector3d::Zero());
      std::vector<Eigen::Vector3d> position(log_.num_scans(), Eigen::Vector3d::Zero());
      std::vector<Eigen::Matrix3d> rotation(log_.num_scans(), Eigen::Matrix3d::Identity());
      std::vector<Eigen::Matrix3d> jacobian_t(log_.num_scans(), Eigen::Matrix3d::Identity());
      for (std::size_t s = 0; s < log_.num_scans(); ++s) {
        const double t = log_.stamps[s] + calib.time_offset;
        Eigen::Quaterniond q;
        if (corrected.interpolate(t, &q, &position[s])) {
          origin[s] = calib.scale * position[s];
          rotation[s] = q.toRotationMatrix();
        }
        jacobian_t[s] = left_jacobian(c.at(t)).transpose();
      }
      double* position_grad = grad + 3 * nodes_.theta.size();
      const double position_factor = kappa_ * position_prior_std_ * calib.scale;
      // p = s t + R (R_C_L p_L + t_C_L), R_C_L = Rz Ry Rx: d p / d roll = R R_C_L (e_x x p_L),
      // d / d pitch = R Rz Ry (e_y x Rx p_L), d / d yaw = R (e_z x R_C_L p_L).
      const Eigen::Matrix3d Rx = Eigen::AngleAxisd(calib.roll, Eigen::Vector3d::UnitX()).matrix();
      const Eigen::Matrix3d Rzy = Eigen::AngleAxisd(calib.yaw, Eigen::Vector3d::UnitZ()).matrix() *
                                  Eigen::AngleAxisd(calib.pitch, Eigen::Vector3d::UnitY()).matrix();
      const Eigen::Matrix3d R_C_L = calib.R_C_L();
      const Eigen::Vector3d t_C_L = calib.t_C_L();
      std::array<double, kJointParams> joint_grad{};
      for (std::size_t i = 0; i < cloud_.size(); ++i) {
        const std::uint32_t s = cloud_.scan[i];
        std::size_t n = 0;
        double a = 0;
        nodes_.bracket(log_.stamps[s] + calib.time_offset, &n, &a);
        if (joint_) {
          const Eigen::Vector3d g = rotation[s].transpose() * point_gradient_[i];  // camera axes
          const Eigen::Vector3d p_L =
              R_C_L.transpose() * (rotation[s].transpose() * (cloud_.p_G[i] - origin[s]) - t_C_L);
          for (int k = 0; k < 3; ++k) joint_grad[k] += g[k];
          joint_grad[kRoll] += g.dot(R_C_L * Eigen::Vector3d::UnitX().cross(p_L));
          joint_grad[kPitch] += g.dot(Rzy * Eigen::Vector3d::UnitY().cross(Rx * p_L));
          joint_grad[kYaw] += g.dot(Eigen::Vector3d::UnitZ().cross(R_C_L * p_L));
          joint_grad[kScale] += point_gradient_[i].dot(position[s]);
        }
        const Eigen::Vector3d g = kappa_ * prior_std_ * jacobian_t[s] *
                                  (cloud_.p_G[i] - origin[s]).cross(point_gradient_[i]);
        for (int k = 0; k < 3; ++k) {
          grad[3 * n + k] += (1 - a) * g[k];
          grad[3 * (n + 1) + k] += a * g[k];
        }
        // dp/d delta = s I.
        for (int k = 0; k < position_axes_; ++k) {
          const double gp = position_factor * point_gradient_[i][k];
          position_grad[position_axes_ * n + k] += (1 - a) * gp;
          position_grad[position_axes_ * (n + 1) + k] += a * gp;
        }
      }
      for (std::size_t k = 0; k < (joint_ ? kJointParams : 0); ++k) {
        grad[prior_size() + k] = kappa_ * kCalibrationUnit[k] * joint_grad[k];
      }
    }
    ++evaluations_;
    return f;
  }

  int evaluations() const { return evaluations_; }

  // The rms over the points of how far the correction u moves them, m.
  double rms_shift(const PoseCorrection& c) {
    const Trajectory corrected = c.apply(trajectory_);
    project(log_, corrected, calib_, Matrix6d::Zero(), &cloud_);
    double sum = 0;
    for (std::size_t i = 0; i < cloud_.size(); ++i) {
      const double t = log_.stamps[cloud_.scan[i]] + calib_.time_offset;
      Eigen::Quaterniond q;
      Eigen::Vector3d position;
      if (!corrected.interpolate(t, &q, &position)) continue;
      // p = s (t + delta) + Exp(theta) v0 moved from s t + v0: s delta + Exp(theta) v0 - v0.
      const Eigen::Vector3d v = cloud_.p_G[i] - calib_.scale * position;
      sum += (calib_.scale * c.delta_at(t) + v - exp_so3(-c.at(t)) * v).squaredNorm();
    }
    return cloud_.size() > 0 ? std::sqrt(sum / static_cast<double>(cloud_.size())) : 0.0;
  }

 private:
  void search_pairs() {
    PairList all;
    radius_pairs(cloud_.p_G, radius_ + skin_, &all);
    pairs_.first.clear();
    pairs_.second.clear();
    for (std::size_t e = 0; e < all.size(); ++e) {
      const std::uint32_t si = cloud_.scan[all.first[e]], sj = cloud_.scan[all.second[e]];
      if ((si > sj ? si - sj : sj - si) < gap_) continue;
      pairs_.first.push_back(all.first[e]);
      pairs_.second.push_back(all.second[e]);
    }
    anchor_.set(cloud_, skin_);
  }

  // The plane kernel's metric of each point, from the cloud as it is (the first evaluation's),
  // held in the world (as CostFunction's).
  void find_planes() {
    const std::vector<SurfaceNormal> surfaces = plane_normals(cloud_.p_G, radius_, planes_);
    metric_.resize(surfaces.size());
    for (std::size_t i = 0; i < surfaces.size(); ++i) metric_[i] = plane_metric(surfaces[i]);
  }

  // (M_i + M_j) d, whose product with d replaces 2 d^2 in the plane kernel's exponent; M as
  // plane_metric holds it, (v, w): v v^T + w I.
  Eigen::Vector3d metric_times(std::uint32_t i, std::uint32_t j, const Eigen::Vector3d& d) const {
    const SymMat3& a = metric_[i];
    const SymMat3& b = metric_[j];
    const Eigen::Vector3d va(a[0], a[1], a[2]), vb(b[0], b[1], b[2]);
    return va * va.dot(d) + vb * vb.dot(d) + (a[3] + b[3]) * d;
  }

  // The point-mean cost with taper over the kept pairs, and dC/dp_i when asked:
  //   C = -M / U,  M = sum_i A_i / (B_i + F),  U = sum_i B_i / (B_i + F)  (points with B_i > 0),
  //   A_i = sum_j w_ij N_ij,  B_i = sum_j w_ij,  F the partner floor (0: U counts the points),
  //   w = (1 - d^2/r^2)^2,  N = (4 pi sigma^2)^(-3/2) exp(-d^2 / (4 sigma^2)), or with the plane
  //   kernel exp(-d^T (M_i + M_j) d / (8 sigma^2)).
  double point_mean(std::vector<Eigen::Vector3d>* grad, std::size_t* points) {
    const std::size_t n = cloud_.size();
    const double r2 = radius_ * radius_;
    const double norm = std::pow(4 * kPi * sigma_ * sigma_, -1.5);
    const double inv4s2 = 1 / (4 * sigma_ * sigma_);
    // Each half of the pairs sums into its own arrays, added in a fixed order: the same bits
    // on any machine.
    const bool parallel = pairs_.size() >= kParallelPoints;
    for (auto* v : {&A_, &B_}) {
      (*v)[0].assign(n, 0.0);
      (*v)[1].assign(parallel ? n : 0, 0.0);
    }
    in_indexed_halves(pairs_.size(), parallel, [&](int h, std::size_t begin, std::size_t end) {
      std::vector<double>& A = A_[h];
      std::vector<double>& B = B_[h];
      for (std::size_t e = begin; e < end; ++e) {
        const std::uint32_t i = pairs_.first[e], j = pairs_.second[e];
        const Eigen::Vector3d d = cloud_.p_G[i] - cloud_.p_G[j];
        const double d2 = d.squaredNorm();
        if (d2 > r2) continue;
        const double exponent = plane_kernel_ ? 0.5 * d.dot(metric_times(i, j, d)) : d2;
        const double q = 1 - d2 / r2, w = q * q, wN = w * norm * std::exp(-exponent * inv4s2);
        A[i] += wN;
        B[i] += w;
        A[j] += wN;
        B[j] += w;
      }
    });
    std::vector<double>& mean = A_[0];  // each point's mean from here on
    std::vector<double>& weight = B_[0];
    double sum = 0, used = 0;
    *points = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (parallel) {
        mean[i] += A_[1][i];
        weight[i] += B_[1][i];
      }
      if (weight[i] > 0) {
        ++*points;
        weight[i] += floor_;  // B_i + F from here on
        mean[i] /= weight[i];
        sum += mean[i];
        used += (weight[i] - floor_) / weight[i];
      }
    }
    if (*points == 0) return 0;
    const double P = used, C = sum / used;  // dU/dB_i = F / (B_i + F)^2
    if (grad) {
      gradient_[0].assign(n, Eigen::Vector3d::Zero());
      gradient_[1].assign(parallel ? n : 0, Eigen::Vector3d::Zero());
      in_indexed_halves(pairs_.size(), parallel, [&](int h, std::size_t begin, std::size_t end) {
        std::vector<Eigen::Vector3d>& G = gradient_[h];
        for (std::size_t e = begin; e < end; ++e) {
          const std::uint32_t i = pairs_.first[e], j = pairs_.second[e];
          const Eigen::Vector3d d = cloud_.p_G[i] - cloud_.p_G[j];
          const double d2 = d.squaredNorm();
          if (d2 > r2) continue;
          const Eigen::Vector3d Md = plane_kernel_ ? metric_times(i, j, d) : Eigen::Vector3d(2 * d);
          const double exponent = plane_kernel_ ? 0.5 * d.dot(Md) : d2;
          const double q = 1 - d2 / r2, w = q * q, N = norm * std::exp(-exponent * inv4s2);
          const Eigen::Vector3d dw = (-4 * q / r2) * d;                // d w / d d
          const Eigen::Vector3d dwN = N * dw - (w * N * inv4s2) * Md;  // d (w N) / d d
          const Eigen::Vector3d gi =
              -((dwN - mean[i] * dw) / weight[i] + (dwN - mean[j] * dw) / weight[j] -
                C * floor_ * (1 / (weight[i] * weight[i]) + 1 / (weight[j] * weight[j])) * dw) /
              P;
          G[i] += gi;
          G[j] -= gi;
        }
      });
      grad->resize(n);
      for (std::size_t i = 0; i < n; ++i) {
        (*grad)[i] =
            parallel ? Eigen::Vector3d(gradient_[0][i] + gradient_[1][i]) : gradient_[0][i];
      }
    }
    return -sum / P;
  }

  const LidarLog& log_;
  const Trajectory& trajectory_;
  Calibration calib_;
  std::uint32_t gap_;
  double sigma_, floor_, radius_ = 0, skin_ = 0;
  bool plane_kernel_;
  PlaneOptions planes_;
  std::vector<SymMat3> metric_;  // the plane kernel's, per point (find_planes)
  PoseCorrection nodes_;
  double prior_std_;
  double position_prior_std_;
  int position_axes_;  // 0: positions not corrected
  bool joint_;
  double kappa_ = 0;
  WorldCloud cloud_;
  PairList pairs_;
  SkinAnchor anchor_;
  std::vector<double> A_[2], B_[2];              // per half of the pairs
  std::vector<Eigen::Vector3d> gradient_[2];     // per half
  std::vector<Eigen::Vector3d> point_gradient_;  // dC/dp_i
  int evaluations_ = 0;
};

PoseCorrectionObjective::PoseCorrectionObjective(const LidarLog& log, const Trajectory& trajectory,
                                                 const Calibration& calib,
                                                 const CostOptions& cost_options,
                                                 const PoseCorrection& nodes, double prior_std,
                                                 double data_weight, double position_prior_std,
                                                 int position_axes, bool joint_calibration)
    : impl_(std::make_unique<Impl>(log, trajectory, calib, cost_options, nodes, prior_std,
                                   position_prior_std, position_axes, joint_calibration)),
      data_weight_(data_weight) {}
PoseCorrectionObjective::~PoseCorrectionObjective() = default;
std::size_t PoseCorrectionObjective::size() const { return impl_->size(); }
double PoseCorrectionObjective::operator()(const double* u, double* grad) {
  return (*impl_)(u, grad, data_weight_);
}
PoseCorrection PoseCorrectionObjective::correction(const double* u) const {
  return impl_->correction(u);
}
Calibration PoseCorrectionObjective::calibration(const double* u) const {
  return impl_->calibration(u);
}
int PoseCorrectionObjective::evaluations() const { return impl_->evaluations(); }
double PoseCorrectionObjective::rms_shift(const PoseCorrection& c) { return impl_->rms_shift(c); }

PoseCorrection PoseCorrection::zero_over(const Trajectory& trajectory, double spacing) {
  PoseCorrection c;
  c.t0 = trajectory.begin_time();
  c.spacing = spacing;
  const double span = trajectory.end_time() - trajectory.begin_time();
  c.theta.assign(std::max<std::size_t>(2, static_cast<std::size_t>(std::ceil(span / spacing)) + 1),
                 Eigen::Vector3d::Zero());
  return c;
}

PoseCorrection true_slow_residual(const Trajectory& smoothed, const Trajectory& truth,
                                  double spacing) {
  const std::vector<Pose>& s = smoothed.poses();
  const std::vector<Pose>& t = truth.poses();
  if (t.size() != s.size()) throw Error("true_slow_residual: the trajectories differ in length");
  PoseCorrection c = PoseCorrection::zero_over(smoothed, spacing);
  c.delta = c.theta;
  std::vector<double> weight(c.theta.size(), 0.0);
  for (std::size_t k = 0; k < s.size(); ++k) {
    const Eigen::Vector3d rotation =
        log_so3(t[k].q_G_C.toRotationMatrix() * s[k].q_G_C.toRotationMatrix().transpose());
    const Eigen::Vector3d position = t[k].t_G_C - s[k].t_G_C;
    std::size_t n = 0;
    double a = 0;
    c.bracket(s[k].stamp, &n, &a);
    for (const auto& [node, w] : {std::pair{n, 1 - a}, std::pair{n + 1, a}}) {
      c.theta[node] += w * rotation;
      c.delta[node] += w * position;
      weight[node] += w;
    }
  }
  for (std::size_t n = 0; n < weight.size(); ++n) {
    if (weight[n] > 0) {
      c.theta[n] /= weight[n];
      c.delta[n] /= weight[n];
    }
  }
  return c;
}

void PoseCorrection::bracket(double t, std::size_t* node, double* weight) const {
  const double last = static_cast<double>(theta.size() - 1);
  const double f = std::clamp((t - t0) / spacing, 0.0, last);
  *node = std::min(static_cast<std::size_t>(f), theta.size() - 2);
  *weight = f - static_cast<double>(*node);
}

Eigen::Vector3d PoseCorrection::at(double t) const { return interpolated(theta, t); }

Eigen::Vector3d PoseCorrection::delta_at(double t) const { return interpolated(delta, t); }

Eigen::Vector3d PoseCorrection::interpolated(const std::vector<Eigen::Vector3d>& values,
                                             double t) const {
  if (values.empty()) return Eigen::Vector3d::Zero();
  if (values.size() == 1) return values[0];
  std::size_t n = 0;
  double a = 0;
  bracket(t, &n, &a);
  return (1 - a) * values[n] + a * values[n + 1];
}

Trajectory PoseCorrection::apply(const Trajectory& trajectory) const {
  std::vector<Pose> poses = trajectory.poses();
  for (Pose& p : poses) {
    p.q_G_C = Eigen::Quaterniond(exp_so3(at(p.stamp)) * p.q_G_C.toRotationMatrix()).normalized();
    p.t_G_C += delta_at(p.stamp);
  }
  return Trajectory(std::move(poses));
}

double PoseCorrection::rms_deg() const {
  if (theta.empty()) return 0;
  double s = 0;
  for (const Eigen::Vector3d& t : theta) s += t.squaredNorm();
  return rad2deg(std::sqrt(s / (3.0 * static_cast<double>(theta.size()))));
}

namespace {

// The rms over poses and axes of difference(raw pose, smoothed pose), a 3-vector.
template <typename Difference>
double rms_per_axis(const Trajectory& raw, const Trajectory& smoothed, const char* name,
                    Difference difference) {
  if (raw.poses().size() != smoothed.poses().size()) {
    throw Error(std::string(name) + ": the two trajectories differ in length");
  }
  const std::size_t n = raw.poses().size();
  if (n < 2) return 0;
  double s = 0;
  for (std::size_t k = 0; k < n; ++k) {
    s += difference(raw.poses()[k], smoothed.poses()[k]).squaredNorm();
  }
  return std::sqrt(s / (3.0 * static_cast<double>(n)));
}

}  // namespace

double white_rotation_noise(const Trajectory& raw, const Trajectory& smoothed) {
  return rms_per_axis(raw, smoothed, "white_rotation_noise", [](const Pose& r, const Pose& s) {
    return log_so3(r.q_G_C.toRotationMatrix() * s.q_G_C.toRotationMatrix().transpose());
  });
}

double white_position_noise(const Trajectory& raw, const Trajectory& smoothed) {
  return rms_per_axis(raw, smoothed, "white_position_noise", [](const Pose& r, const Pose& s) {
    return Eigen::Vector3d(r.t_G_C - s.t_G_C);
  });
}

PoseCorrectionReport estimate_pose_correction(const LidarLog& log, const Trajectory& trajectory,
                                              const Calibration& calib,
                                              const CostOptions& cost_options,
                                              double rotation_noise,
                                              const PoseCorrectionOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("invalid pose correction options: " + why);
  if (options.stride < 1) throw Error("invalid pose correction options: stride must be >= 1");
  const auto start = std::chrono::steady_clock::now();
  if (trajectory.poses().size() < 2) throw Error("pose correction needs at least two poses");
  PoseCorrectionReport report;
  report.stride = options.stride;
  const PoseCorrection nodes = PoseCorrection::zero_over(trajectory, options.node_spacing);
  const double span = trajectory.end_time() - trajectory.begin_time();
  report.correction = nodes;
  report.calibration = calib;
  if (!(rotation_noise > 0)) {
    report.termination = "no pose noise";
    return report;
  }
  // The white noise averaged over one node spacing, with a margin.
  const double rate = static_cast<double>(trajectory.poses().size() - 1) / span;
  const double root = std::sqrt(std::max(1.0, rate * options.node_spacing));
  report.prior_std = options.prior_factor * rotation_noise / root;
  report.position_prior_std = options.prior_factor * options.position_noise / root;

  const LidarLog thinned = options.stride > 1 ? log.thinned(options.stride) : LidarLog{};
  CostOptions correction_cost = cost_options;
  if (options.min_scan_gap > 0) correction_cost.min_scan_gap = options.min_scan_gap;
  correction_cost.plane_kernel = cost_options.plane_kernel && options.plane_kernel;
  PoseCorrectionObjective objective(options.stride > 1 ? thinned : log, trajectory, calib,
                                    correction_cost, nodes, report.prior_std, options.data_weight,
                                    report.position_prior_std, options.position_axes,
                                    options.joint_calibration);
  std::vector<double> u(objective.size(), 0.0);
  auto f = [](unsigned, const double* x, double* grad, void* data) {
    return (*static_cast<PoseCorrectionObjective*>(data))(x, grad);
  };
  report.initial_objective = objective(u.data(), nullptr);
  nlopt::opt opt(nlopt::LD_LBFGS, static_cast<unsigned>(u.size()));
  opt.set_min_objective(f, &objective);
  opt.set_maxeval(options.max_evaluations);
  opt.set_ftol_rel(1e-10);
  double value = report.initial_objective;
  try {
    const nlopt::result r = opt.optimize(u, value);
    report.termination = r == nlopt::MAXEVAL_REACHED ? "maxeval reached" : "converged";
  } catch (const nlopt::roundoff_limited&) {
    report.termination = "roundoff limited";  // u holds the best point found
  } catch (const std::runtime_error& e) {
    if (dynamic_cast<const Error*>(&e)) throw;
    report.termination = std::string("failure (") + e.what() + ")";
  }
  // NLopt leaves u at its best point; keep no correction if that is no better than none.
  report.final_objective = value;
  report.evaluations = objective.evaluations();
  if (value < report.initial_objective) {
    report.correction = objective.correction(u.data());
    report.calibration = objective.calibration(u.data());
    if (options.project_out_calibration) project_out_calibration(trajectory, &report.correction);
    report.rms_shift = objective.rms_shift(report.correction);
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

CorrectedCalibrationReport calibrate_correcting_poses(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& cost_options,
    const std::vector<KernelStage>& stages, const CalibrateOptions& options,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend, int rounds,
    double rotation_noise, const PoseCorrectionOptions& correction_options) {
  if (rounds < 0) throw Error("pose correction rounds must not be negative");
  if (stages.empty()) throw Error("a kernel schedule needs at least one stage");
  CorrectedCalibrationReport report;
  report.calibration =
      calibrate_coarse_to_fine(log, trajectory, cost_options, stages, options, make_backend);
  report.before_correction = report.calibration;
  if (!(rotation_noise > 0)) return report;
  const KernelStage& last = stages.back();
  CostOptions last_cost = cost_options;
  last_cost.sigma = last.sigma;
  last_cost.radius = last.radius;
  const LidarLog last_log = last.stride > 1 ? log.thinned(last.stride) : LidarLog{};
  KernelStage again = last;
  again.stride = 1;
  PoseCorrectionOptions correction = correction_options;
  if (correction.stride == 0) {
    const double pairs = static_cast<double>(report.calibration.final_evaluation.pairs);
    correction.stride =
        static_cast<std::size_t>(std::max(1.0, std::ceil(std::sqrt(pairs / correction.max_pairs))));
  }
  const LidarLog& final_log = last.stride > 1 ? last_log : log;
  for (int round = 0; round < rounds; ++round) {
    report.corrections.push_back(estimate_pose_correction(
        final_log, trajectory, report.calibration.result, last_cost, rotation_noise, correction));
    report.calibration.seconds += report.corrections.back().seconds;
    // A correction that moves the points by a small part of the kernel cannot move the search
    // much: stop there rather than pay for another search.
    if (!correction.joint_calibration &&
        report.corrections.back().rms_shift < correction.min_shift * last_cost.sigma) {
      break;
    }
    const Trajectory corrected = report.corrections.back().correction.apply(trajectory);
    CalibrateOptions from = options;
    from.initial = report.corrections.back().calibration;
    from.box_centre = options.box_centre.value_or(options.initial);
    const CalibrationReport r =
        calibrate_coarse_to_fine(final_log, corrected, cost_options, {again}, from, make_backend);
    report.calibration.add_effort(r);
    report.calibration.take_outcome(r);
    report.calibration.neighbour_searches += r.neighbour_searches;
    report.round_results.push_back(r.result);
  }
  return report;
}

}  // namespace rqecal
