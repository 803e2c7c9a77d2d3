#include "rqecal/plane_refinement.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>

#include "parallel.hpp"
#include "plane_fit.hpp"
#include "reduced_normal_equations.hpp"
#include "rqecal/error.hpp"
#include "voxel_sort.hpp"

namespace rqecal {

bool PlaneRefinementOptions::IsValid(std::string* why) const {
  const auto fail = [&](const char* message) {
    if (why) *why = std::string("plane refinement: ") + message;
    return false;
  };
  if (!(node_spacing > 0)) return fail("node_spacing must be positive");
  if (!(smoothness >= 0)) return fail("smoothness must not be negative");
  if (!(patch_size > 0)) return fail("patch_size must be positive");
  if (patch_levels < 1) return fail("patch_levels must be at least 1");
  if (patch_min_points < 4) return fail("patch_min_points must be at least 4");
  if (!(patch_flatness > 0)) return fail("patch_flatness must be positive");
  if (!(first_round_flatness > 0)) return fail("first_round_flatness must be positive");
  if (!(patch_trim >= 0 && patch_trim < 1e6)) {
    return fail("patch_trim must be 0 (none) or a positive number of robust stds");
  }
  if (!(association_half_angle > 0)) return fail("association_half_angle must be positive");
  if (voxel_grids < 1) return fail("voxel_grids must be at least 1");
  if (first_voxel_grid < 0) return fail("first_voxel_grid must not be negative");
  if (iterations < 1) return fail("iterations must be at least 1");
  if (association_rounds < 1) return fail("association_rounds must be at least 1");
  if (max_nodes < 2) return fail("max_nodes must be at least 2");
  return true;
}

namespace {

constexpr std::uint32_t kNoPatch = UINT32_MAX;
constexpr int kCalParams = 7;  // x .. scale; the time offset is held
constexpr double kGate = 4;
constexpr double kMaxGated = 0.1;
constexpr double kMaxChi2 = 1.5;

// Patch per point (kNoPatch: none): voxels of options.patch_size, each halved until its points
// are planar and spread in two directions (PlaneRefinementOptions). The voxels are aligned with
// `frame` (world from voxel frame), so that the same log in another world frame gets the same
// patches.
std::vector<std::uint32_t> find_patches(const std::vector<Eigen::Vector3d>& p,
                                        const std::vector<std::uint32_t>& usable,
                                        const Eigen::Isometry3d& frame,
                                        const PlaneRefinementOptions& options,
                                        std::uint32_t* count) {
  const Eigen::Isometry3d to_voxels = frame.inverse();
  std::vector<std::uint32_t> patch(p.size(), kNoPatch);
  std::vector<std::vector<std::uint32_t>> groups{usable}, next;
  std::vector<std::array<std::int64_t, 3>> cells;
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed;
  std::vector<std::uint32_t> members;
  *count = 0;
  // A voxel's returns: a patch where they are flat and spread in two directions (trimmed, if
  // enough remain), halved at the next level where they are not flat, else left out.
  const auto take_voxel = [&](int level) {
    Eigen::Vector3d stds;
    fit_plane(p, members, 0, members.size(), &stds);
    if (stds[0] > options.patch_flatness) {
      if (level + 1 < options.patch_levels) next.push_back(members);
      return;
    }
    if (stds[1] < options.patch_flatness) return;  // a line, not a plane
    if (options.patch_trim > 0) trim_off_plane(p, options.patch_trim, &members);
    if (members.size() < options.patch_min_points) return;
    for (const std::uint32_t i : members) patch[i] = *count;
    ++*count;
  };
  double size = options.patch_size;
  for (int level = 0; level < options.patch_levels && !groups.empty(); ++level, size /= 2) {
    next.clear();
    for (const std::vector<std::uint32_t>& group : groups) {
      cells.clear();
      for (const std::uint32_t i : group) {
        const Eigen::Vector3d c = (to_voxels * p[i] / size).array().floor();
        cells.push_back({static_cast<std::int64_t>(c.x()), static_cast<std::int64_t>(c.y()),
                         static_cast<std::int64_t>(c.z())});
      }
      sort_by_voxel(cells, group, &keyed);
      for (std::size_t a = 0; a < keyed.size();) {
        std::size_t b = a + 1;
        while (b < keyed.size() && keyed[b].first == keyed[a].first) ++b;
        if (b - a >= options.patch_min_points) {
          members.clear();
          for (std::size_t k = a; k < b; ++k) members.push_back(keyed[k].second);
          take_voxel(level);
        }
        a = b;
      }
    }
    groups.swap(next);
  }
  return patch;
}

// Two unit vectors across a unit normal, orthogonal to it and to each other.
void tangent_basis(const Eigen::Vector3d& n, Eigen::Vector3d* u1, Eigen::Vector3d* u2) {
  const Eigen::Vector3d helper =
      std::abs(n.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  *u1 = n.cross(helper).normalized();
  *u2 = n.cross(*u1);
}

// The smoothed pose at a scan's stamp and its place between the correction's nodes.
struct ScanPose {
  bool valid = false;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  std::size_t node = 0;
  double weight = 0;  // of node + 1
};

// What one patch leaves for the back-substitution of its step (Schur complement).
struct PatchSolve {
  Eigen::LLT<Eigen::Matrix3d> llt;
  std::vector<std::uint32_t> columns;
  Eigen::Matrix<double, 3, Eigen::Dynamic> C;  // L^-1 B
  Eigen::Vector3d g;                           // L^-1 g_patch
};

// The patches' terms accumulated apart (refine_on_planes' two parts).
struct Part {
  Part(std::size_t nodes, int globals, std::size_t columns)
      : normal(nodes, globals), g(static_cast<Eigen::Index>(columns)), local(columns, -1) {}
  ReducedNormalEquations normal;
  Eigen::VectorXd g;
  std::vector<int> local;          // a column's place among the patch's columns, or -1
  std::vector<Eigen::Vector3d> B;  // the patch's coupling to its columns
};

// What one Gauss-Newton step builds the patches' terms from.
struct PatchTerms {
  const std::vector<Eigen::Vector3d>& points_L;
  const std::vector<std::uint32_t>& scan_of;
  const std::vector<ScanPose>& scan_pose;
  const std::vector<Eigen::Matrix3d>& R_k;  // the scans' corrected poses
  const std::vector<Eigen::Vector3d>& t_k;
  const std::vector<std::uint32_t>& order;  // the returns on patches, patch by patch
  const std::vector<std::size_t>& patch_begin;
  const std::vector<Plane>& planes;
  const std::vector<double>& residual;  // across its patch, and the beam's share across it
  const std::vector<double>& across;
  const std::vector<char>& active;   // not gated
  std::array<int, kCalParams> slot;  // a calibration parameter's column after the nodes', or -1
  std::size_t n_nodes;
  double scale;
  Eigen::Matrix3d R_CL, dR[3];  // R_C_L and its derivatives in roll, pitch, yaw
  Eigen::Vector3d t_CL;
  double w, sigma2;  // a residual's weight, and the range noise's variance
};

// Patch P's returns added to part's normal equations, with the patch eliminated (its Schur
// complement); what the back-substitution needs is left in *out.
void add_patch(const PatchTerms& t, std::uint32_t P, Part* part, PatchSolve* out) {
  constexpr int kMaxColumns = 12 + kCalParams;
  std::array<std::uint32_t, kMaxColumns> col{};
  std::array<double, kMaxColumns> J{}, G{};
  const double s = t.scale, w = t.w, sigma2 = t.sigma2;
  const Eigen::Matrix3d& R_CL = t.R_CL;
  const Eigen::Vector3d& n = t.planes[P].normal;
  Eigen::Vector3d u1, u2;
  tangent_basis(n, &u1, &u2);
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d gp = Eigen::Vector3d::Zero();
  PatchSolve& solve = *out;
  solve.columns.clear();
  part->B.clear();
  for (std::size_t k = t.patch_begin[P]; k < t.patch_begin[P + 1]; ++k) {
    if (!t.active[k]) continue;
    const std::uint32_t i = t.order[k];
    const std::uint32_t scan = t.scan_of[i];
    const ScanPose& sp = t.scan_pose[scan];
    const Eigen::Matrix3d& R = t.R_k[scan];
    const Eigen::Vector3d& p_L = t.points_L[i];
    const Eigen::Vector3d u_L = p_L.normalized();
    const Eigen::Vector3d Rq = R * (R_CL * p_L + t.t_CL);
    const Eigen::Vector3d rel = s * t.t_k[scan] + Rq - t.planes[P].centre;
    const double r = t.residual[k];  // n . rel, from the gate's pass
    const Eigen::Vector3d beam = R * (R_CL * u_L);
    const double gb = t.across[k];  // n . beam: the range noise's share across the patch
    int m = 0;
    const Eigen::Vector3d rot = Rq.cross(n), rot_g = beam.cross(n);
    for (int side = 0; side < 2; ++side) {
      const double hat = side == 0 ? 1 - sp.weight : sp.weight;
      const std::size_t node = sp.node + static_cast<std::size_t>(side);
      for (int c = 0; c < 3; ++c) {
        col[m] = static_cast<std::uint32_t>(6 * node + c);
        J[m] = hat * s * n[c];
        G[m++] = 0;
      }
      for (int c = 0; c < 3; ++c) {
        col[m] = static_cast<std::uint32_t>(6 * node + 3 + c);
        J[m] = hat * rot[c];
        G[m++] = hat * rot_g[c];
      }
    }
    const Eigen::Vector3d n_R = R.transpose() * n;
    for (int j = 0; j < kCalParams; ++j) {
      if (t.slot[j] < 0) continue;
      col[m] = static_cast<std::uint32_t>(6 * t.n_nodes + t.slot[j]);
      if (j < 3) {
        J[m] = n_R[j];
        G[m] = 0;
      } else if (j < 6) {
        J[m] = n_R.dot(t.dR[j - 3] * p_L);
        G[m] = n_R.dot(t.dR[j - 3] * u_L);
      } else {
        J[m] = n.dot(t.t_k[scan]);
        G[m] = 0;
      }
      ++m;
    }
    const Eigen::Vector3d Jp(-1, u1.dot(rel), u2.dot(rel));
    const Eigen::Vector3d Gp(0, u1.dot(beam), u2.dot(beam));
    part->normal.add_outer(col.data(), J.data(), m, w);
    for (int a = 0; a < m; ++a) {
      const double wa = w * J[a];
      part->g[col[a]] += -wa * r + sigma2 * w * gb * G[a];
      int& l = part->local[col[a]];
      if (l < 0) {
        l = static_cast<int>(solve.columns.size());
        solve.columns.push_back(col[a]);
        part->B.push_back(Eigen::Vector3d::Zero());
      }
      part->B[static_cast<std::size_t>(l)] += wa * Jp;
    }
    A += w * Jp * Jp.transpose();
    gp += -w * r * Jp + sigma2 * w * gb * Gp;
  }
  // The patch eliminated: S -= B^T A^-1 B, g -= B^T A^-1 gp.
  A.diagonal().array() += 1e-12 * A.trace() + 1e-30;
  solve.llt.compute(A);
  const std::size_t cols = solve.columns.size();
  solve.C.resize(3, static_cast<Eigen::Index>(cols));
  for (std::size_t c = 0; c < cols; ++c) {
    solve.C.col(static_cast<Eigen::Index>(c)) = part->B[c];
    part->local[solve.columns[c]] = -1;
  }
  solve.llt.matrixL().solveInPlace(solve.C);
  solve.g = solve.llt.matrixL().solve(gp);
  part->normal.subtract(solve.columns, solve.C);
  const Eigen::VectorXd Ctg = solve.C.transpose() * solve.g;
  for (std::size_t a = 0; a < cols; ++a) {
    part->g[solve.columns[a]] -= Ctg[static_cast<Eigen::Index>(a)];
  }
}

// The raw poses' prior on the correction's nodes: their residuals against the smoothed poses on
// the nodes' hat functions (H banded: its diagonal and first off-diagonal; b per component),
// weighed by the white noise the smoothing took away, and the smoothness of the correction.
struct PosePrior {
  std::vector<double> h_diag, h_off;
  std::vector<Eigen::Matrix<double, 6, 1>> b_raw;
  double pose_std[6];
  double smoothness;

  PosePrior(const std::vector<Pose>& raw, const std::vector<Pose>& smooth,
            const PoseCorrection& nodes, double position_noise, double rotation_noise,
            double smoothness_weight)
      : h_diag(nodes.theta.size(), 0),
        h_off(nodes.theta.size(), 0),
        b_raw(nodes.theta.size(), Eigen::Matrix<double, 6, 1>::Zero()),
        pose_std{position_noise, position_noise, position_noise,
                 rotation_noise, rotation_noise, rotation_noise},
        smoothness(smoothness_weight) {
    for (std::size_t k = 0; k < raw.size(); ++k) {
      Eigen::Matrix<double, 6, 1> residual;
      residual.head<3>() = raw[k].t_G_C - smooth[k].t_G_C;
      residual.tail<3>() =
          log_so3(raw[k].q_G_C.toRotationMatrix() * smooth[k].q_G_C.toRotationMatrix().transpose());
      std::size_t n = 0;
      double a = 0;
      nodes.bracket(smooth[k].stamp, &n, &a);
      h_diag[n] += (1 - a) * (1 - a);
      h_diag[n + 1] += a * a;
      h_off[n] += (1 - a) * a;
      b_raw[n] += (1 - a) * residual;
      b_raw[n + 1] += a * residual;
    }
  }

  // Its terms at `correction` added to the node columns of *normal and *g.
  void add_to(const PoseCorrection& correction, ReducedNormalEquations* normal,
              Eigen::VectorXd* g) const {
    const std::size_t n_nodes = correction.theta.size();
    for (int c = 0; c < 6; ++c) {
      const double inv = 1 / (pose_std[c] * pose_std[c]);
      const auto value = [&](std::size_t n) {
        return c < 3 ? correction.delta[n][c] : correction.theta[n][c - 3];
      };
      // S(i, j) and S(j, i) += m / std^2, and the gradient at the correction so far.
      const auto add = [&](std::size_t i, std::size_t j, double m) {
        normal->add(6 * i + c, 6 * j + c, m * inv);
        (*g)[6 * i + c] -= m * inv * value(j);
        if (i != j) (*g)[6 * j + c] -= m * inv * value(i);
      };
      for (std::size_t n = 0; n < n_nodes; ++n) {
        (*g)[6 * n + c] += b_raw[n][c] * inv;
        add(n, n, h_diag[n]);
        if (n + 1 < n_nodes) add(n, n + 1, h_off[n]);
      }
      static constexpr double kSecondDifference[3] = {1, -2, 1};
      for (std::size_t n = 0; n + 2 < n_nodes; ++n) {
        for (int a = 0; a < 3; ++a) {
          for (int b = a; b < 3; ++b) {
            add(n + a, n + b, smoothness * kSecondDifference[a] * kSecondDifference[b]);
          }
        }
      }
    }
  }
};

// Each return against its own expected spread, the range noise `sigma` across its patch (and a
// quarter of it for what the model misses): another surface's returns near an edge lie off the
// patch by more than the noise there. A patch that loses more than kMaxGated of its returns so,
// or whose kept residuals exceed their spread kMaxChi2 times in the mean square, is a mixture,
// and is left out whole (*active).
void gate_mixed_patches(double sigma, const std::vector<std::size_t>& patch_begin,
                        const std::vector<double>& residual, const std::vector<double>& across,
                        std::vector<char>* active) {
  std::vector<char>& on = *active;
  for (std::size_t P = 0; P + 1 < patch_begin.size(); ++P) {
    std::size_t gated = 0;
    for (std::size_t k = patch_begin[P]; k < patch_begin[P + 1]; ++k) {
      const double spread = sigma * std::sqrt(across[k] * across[k] + 1.0 / 16);
      on[k] = std::abs(residual[k]) <= kGate * spread;
      gated += !on[k];
    }
    double chi2 = 0;
    for (std::size_t k = patch_begin[P]; k < patch_begin[P + 1]; ++k) {
      if (!on[k]) continue;
      chi2 += residual[k] * residual[k] / (sigma * sigma * (across[k] * across[k] + 1.0 / 16));
    }
    const double count = static_cast<double>(patch_begin[P + 1] - patch_begin[P]);
    if (chi2 > kMaxChi2 * (count - static_cast<double>(gated))) {
      gated = patch_begin[P + 1] - patch_begin[P];
    }
    if (gated > kMaxGated * count) {
      std::fill(on.begin() + static_cast<std::ptrdiff_t>(patch_begin[P]),
                on.begin() + static_cast<std::ptrdiff_t>(patch_begin[P + 1]), 0);
    }
  }
}

// The range noise from second differences of neighbouring returns on one patch in one scan:
// r_(i-1) - 2 r_i + r_(i+1) has variance sigma^2 (g_(i-1)^2 + 4 g_i^2 + g_(i+1)^2) (g = n . b),
// and the smooth part of what the model misses cancels. The residuals' own spread would not do:
// a biased tilt makes the beams graze and shrinks them. 0 where no three neighbours are active.
double range_noise_across_patches(const std::vector<std::uint32_t>& order,
                                  const std::vector<std::uint32_t>& entry_patch,
                                  const std::vector<std::uint32_t>& scan_of,
                                  const std::vector<double>& residual,
                                  const std::vector<double>& across,
                                  const std::vector<char>& active) {
  double d2_sum = 0, g2_sum = 0;
  for (std::size_t k = 1; k + 1 < order.size(); ++k) {
    const std::uint32_t i = order[k];
    if (order[k - 1] + 1 != i || order[k + 1] != i + 1 || !active[k - 1] || !active[k] ||
        !active[k + 1] || entry_patch[k - 1] != entry_patch[k + 1] ||
        scan_of[order[k - 1]] != scan_of[order[k + 1]]) {
      continue;
    }
    const double d = residual[k - 1] - 2 * residual[k] + residual[k + 1];
    d2_sum += d * d;
    g2_sum +=
        across[k - 1] * across[k - 1] + 4 * across[k] * across[k] + across[k + 1] * across[k + 1];
  }
  return g2_sum > 0 ? std::sqrt(d2_sum / g2_sum) : 0.0;
}

}  // namespace

PlaneRefinementReport refine_on_planes(const LidarLog& returns, const Trajectory& raw_poses,
                                       const Trajectory& smoothed_poses, const Calibration& start,
                                       const std::array<bool, kNumParams>& free,
                                       const PlaneRefinementOptions& options,
                                       const LidarLog* association) {
  const auto clock_start = std::chrono::steady_clock::now();
  std::string why;
  if (!options.IsValid(&why)) throw Error(why);
  const std::vector<Pose>& raw = raw_poses.poses();
  const std::vector<Pose>& smooth = smoothed_poses.poses();
  if (raw.size() != smooth.size() || raw.size() < 2) {
    throw Error("plane refinement: the raw and smoothed poses differ in length");
  }
  PlaneRefinementReport report;
  report.start = start;
  report.position_noise = white_position_noise(raw_poses, smoothed_poses);
  report.rotation_noise = white_rotation_noise(raw_poses, smoothed_poses);
  if (!(report.position_noise > 0) || !(report.rotation_noise > 0)) {
    throw Error(
        "plane refinement: smoothing took no noise off the poses (they are noise-free or "
        "unsmoothed), so there is no pose noise to weigh them by");
  }

  // The association sees the ranges smoothed along the scans.
  LidarLog smoothed_here;
  if (association == nullptr) {
    smoothed_here = returns.smoothed_ranges(options.association_half_angle, kSameSurfaceJump);
    association = &smoothed_here;
  } else if (association->num_points() != returns.num_points() ||
             association->scan_begin != returns.scan_begin) {
    throw Error("plane refinement: the association's returns are not the returns' own");
  }

  // Nodes over the poses' span, and each scan's smoothed pose.
  const double span = smoothed_poses.end_time() - smoothed_poses.begin_time();
  double spacing = options.node_spacing;
  if (span / spacing + 1 > static_cast<double>(options.max_nodes)) {
    spacing = span / static_cast<double>(options.max_nodes - 1);
  }
  PoseCorrection correction = PoseCorrection::zero_over(smoothed_poses, spacing);
  const std::size_t n_nodes = correction.theta.size();
  correction.delta.assign(n_nodes, Eigen::Vector3d::Zero());
  std::vector<ScanPose> scan_pose(returns.num_scans());
  for (std::size_t k = 0; k < returns.num_scans(); ++k) {
    Eigen::Quaterniond q;
    Eigen::Vector3d t;
    const double stamp = returns.stamps[k] + start.time_offset;
    if (!smoothed_poses.interpolate(stamp, &q, &t)) continue;
    ScanPose& s = scan_pose[k];
    s.valid = true;
    s.R = q.toRotationMatrix();
    s.t = t;
    correction.bracket(stamp, &s.node, &s.weight);
  }
  // Positions from the scans' mean: the scale acts about the world's origin, and far from it
  // (geodetic coordinates) its column would all but repeat the nodes' translations. A shift of
  // the whole cloud changes nothing else: each patch's offset takes it.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  std::size_t valid_scans = 0;
  for (const ScanPose& sp : scan_pose) {
    if (!sp.valid) continue;
    centre += sp.t;
    ++valid_scans;
  }
  if (valid_scans > 0) centre /= static_cast<double>(valid_scans);
  for (ScanPose& sp : scan_pose) sp.t -= centre;
  std::vector<std::uint32_t> scan_of(returns.num_points());
  std::vector<std::uint32_t> usable;
  for (std::size_t k = 0; k < returns.num_scans(); ++k) {
    for (std::size_t i = returns.scan_begin[k]; i < returns.scan_begin[k + 1]; ++i) {
      scan_of[i] = static_cast<std::uint32_t>(k);
      if (scan_pose[k].valid && returns.points_L[i].norm() > 0) {
        usable.push_back(static_cast<std::uint32_t>(i));
      }
    }
  }
  report.returns = usable.size();

  // The free calibration parameters' columns after the nodes'.
  std::array<int, kCalParams> slot{};
  int n_cal = 0;
  for (int j = 0; j < kCalParams; ++j) slot[j] = free[j] ? n_cal++ : -1;
  const std::size_t n_x = 6 * n_nodes + static_cast<std::size_t>(n_cal);

  Calibration calib = start;
  // Each scan's pose with the correction so far.
  std::vector<Eigen::Matrix3d> R_k(scan_pose.size());
  std::vector<Eigen::Vector3d> t_k(scan_pose.size());
  const auto correct_scan_poses = [&] {
    for (std::size_t k = 0; k < scan_pose.size(); ++k) {
      const ScanPose& sp = scan_pose[k];
      if (!sp.valid) continue;
      const double a = sp.weight;
      R_k[k] =
          exp_so3((1 - a) * correction.theta[sp.node] + a * correction.theta[sp.node + 1]) * sp.R;
      t_k[k] = sp.t + (1 - a) * correction.delta[sp.node] + a * correction.delta[sp.node + 1];
    }
  };
  correct_scan_poses();
  // The voxels' frame: the first scan's pose, so that another world frame gives the same
  // patches, turned about its z axis and shifted from it by a generic amount. A surface lying
  // on a voxel face (a wall in line with the world's axes, a first pose at the origin) would
  // split into two interleaved halves, each offset by its returns' noise, which the room's
  // walls did (z 13.3 -> 5.8 mm over four seeds with the grid shifted by 0.19 m). Not tilted
  // further: voxels cutting the forest's trunks obliquely cost its z 3 mm (docs/cost.md).
  const auto voxel_frame = [&](int grid) {
    Eigen::Isometry3d frame = Eigen::Isometry3d::Identity();
    for (std::size_t k = 0; k < scan_pose.size(); ++k) {
      if (!scan_pose[k].valid) continue;
      frame.linear() = R_k[k];
      frame.translation() = calib.scale * t_k[k];
      break;
    }
    // Further grids step by irrational fractions of the voxel's symmetry (a quarter turn, a
    // voxel), so that no two share faces.
    const double j = grid;
    Eigen::Isometry3d generic = Eigen::Isometry3d::Identity();
    generic.linear() = exp_so3(Eigen::Vector3d(0, 0, 0.29 + j * 0.618034 * M_PI / 2));
    generic.translation() = Eigen::Vector3d(0.37, 0.23, 0.11) +
                            j * options.patch_size * Eigen::Vector3d(0.618034, 0.414214, 0.732051);
    return frame * generic;
  };
  std::vector<Eigen::Vector3d> world(returns.num_points(), Eigen::Vector3d::Zero());
  const auto project_all = [&](const LidarLog& log) {
    const Eigen::Matrix3d R_CL = calib.R_C_L();
    for (const std::uint32_t i : usable) {
      const std::uint32_t k = scan_of[i];
      world[i] = calib.scale * t_k[k] + R_k[k] * (R_CL * log.points_L[i] + calib.t_C_L());
    }
  };

  const PosePrior prior(raw, smooth, correction, report.position_noise, report.rotation_noise,
                        options.smoothness);

  std::vector<std::uint32_t> order;  // the returns on patches, patch by patch
  std::vector<std::uint32_t> entry_patch;  // order's patches
  std::vector<std::size_t> patch_begin;
  std::vector<Plane> planes;
  std::vector<double> residual, across, magnitude;
  std::vector<char> active;
  std::vector<PatchSolve> solves;
  // The patches' terms in two parts, each accumulated on its own (on two threads for large
  // logs) and then added to part 0's: the same bits on one thread or two.
  Part parts[2] = {Part(n_nodes, n_cal, n_x), Part(n_nodes, n_cal, n_x)};
  ReducedNormalEquations& normal = parts[0].normal;
  Eigen::VectorXd& g = parts[0].g;
  for (int round = 0; round < options.association_rounds; ++round) {
    // Patches found on the smoothed ranges, then fitted to the raw ones; found again on the
    // refined cloud in each further round.
    project_all(*association);
    // Each return on its patch in each of voxel_grids grids, weighed 1 / voxel_grids in each:
    // the answer depends less on where the voxels fall, though it is no more accurate on
    // average (docs/cost.md, "Where the voxels fall").
    PlaneRefinementOptions round_options = options;
    round_options.patch_flatness = options.flatness_in_round(round);
    std::uint32_t n_patches = 0;
    order.clear();
    entry_patch.clear();
    for (int grid = 0; grid < options.voxel_grids; ++grid) {
      std::uint32_t grid_patches = 0;
      const std::vector<std::uint32_t> patch_of =
          find_patches(world, usable, voxel_frame(options.first_voxel_grid + grid), round_options,
                       &grid_patches);
      const std::size_t first = order.size();
      for (const std::uint32_t i : usable) {
        if (patch_of[i] != kNoPatch) order.push_back(i);
      }
      std::stable_sort(order.begin() + static_cast<std::ptrdiff_t>(first), order.end(),
                       [&](std::uint32_t a, std::uint32_t b) { return patch_of[a] < patch_of[b]; });
      for (std::size_t k = first; k < order.size(); ++k) {
        entry_patch.push_back(n_patches + patch_of[order[k]]);
      }
      n_patches += grid_patches;
    }
    report.returns_on_patches = order.size() / static_cast<std::size_t>(options.voxel_grids);
    report.patches = n_patches;
    if (report.returns_on_patches < 100) {
      throw Error("plane refinement: " + std::to_string(report.returns_on_patches) +
                  " returns on planar patches, too few to refine on");
    }
    patch_begin.assign(n_patches + 1, 0);
    for (const std::uint32_t P : entry_patch) ++patch_begin[P + 1];
    for (std::uint32_t P = 0; P < n_patches; ++P) patch_begin[P + 1] += patch_begin[P];
    project_all(returns);
    planes.resize(n_patches);
    for (std::uint32_t P = 0; P < n_patches; ++P) {
      planes[P] = fit_plane(world, order, patch_begin[P], patch_begin[P + 1]);
    }

    residual.resize(order.size());
    across.resize(order.size());
    magnitude.resize(order.size());
    active.assign(order.size(), 1);
    solves.resize(n_patches);
    // The two parts split the returns on patches in half, at a patch's start.
    std::uint32_t part_begin[3] = {0, 0, n_patches};
    while (part_begin[1] < n_patches && patch_begin[part_begin[1]] < order.size() / 2) {
      ++part_begin[1];
    }
    const bool parallel = order.size() >= kParallelPoints;
    for (int iteration = 0;; ++iteration) {
      for (Part& part : parts) {
        part.normal.clear();
        part.g.setZero();
      }
      const double s = calib.scale;
      const Eigen::Matrix3d Rx = rotation_from_rpy(calib.roll, 0, 0);
      const Eigen::Matrix3d Ry = rotation_from_rpy(0, calib.pitch, 0);
      const Eigen::Matrix3d Rz = rotation_from_rpy(0, 0, calib.yaw);
      const Eigen::Matrix3d R_CL = Rz * Ry * Rx;
      const Eigen::Matrix3d dR[3] = {R_CL * skew(Eigen::Vector3d::UnitX()),
                                     Rz * Ry * skew(Eigen::Vector3d::UnitY()) * Rx,
                                     skew(Eigen::Vector3d::UnitZ()) * R_CL};
      // Returns far off their patch (another surface in the voxel, a mixed edge) are left out of
      // this step: beyond kGate robust stds (1.4826 median |r|) of all residuals.
      in_two_halves(n_patches, parallel, [&](std::size_t P_begin, std::size_t P_end) {
        for (std::size_t P = P_begin; P < P_end; ++P) {
          const Eigen::Vector3d& n = planes[P].normal;
          for (std::size_t k = patch_begin[P]; k < patch_begin[P + 1]; ++k) {
            const std::uint32_t i = order[k];
            const Eigen::Matrix3d& R = R_k[scan_of[i]];
            const Eigen::Vector3d& p_L = returns.points_L[i];
            residual[k] =
                n.dot(s * t_k[scan_of[i]] + R * (R_CL * p_L + calib.t_C_L()) - planes[P].centre);
            across[k] = n.dot(R * (R_CL * p_L.normalized()));
            magnitude[k] = std::abs(residual[k]);
          }
        }
      });
      const auto middle = magnitude.begin() + static_cast<std::ptrdiff_t>(magnitude.size() / 2);
      std::nth_element(magnitude.begin(), middle, magnitude.end());
      const double gate = kGate * 1.4826 * *middle;
      // A rough noise level for the gate below: the kept residuals over their share of the range
      // noise, E r^2 = sigma^2 (n . b)^2 and what the model misses.
      double sum_r2 = 0, sum_g2 = 0;
      std::size_t kept = 0;
      const auto estimate = [&] {
        sum_r2 = sum_g2 = 0;
        kept = 0;
        for (std::size_t k = 0; k < order.size(); ++k) {
          if (!active[k]) continue;
          sum_r2 += residual[k] * residual[k];
          sum_g2 += across[k] * across[k];
          ++kept;
        }
        return std::sqrt(sum_r2 / std::max(sum_g2, 1e-12));
      };
      for (std::size_t k = 0; k < order.size(); ++k) active[k] = std::abs(residual[k]) <= gate;
      // Not in the first round: there the start's own error would pass for a mixture.
      if (round > 0) gate_mixed_patches(estimate(), patch_begin, residual, across, &active);
      estimate();
      const double sigma_estimate =
          range_noise_across_patches(order, entry_patch, scan_of, residual, across, active);
      report.returns_gated = (order.size() - kept) / static_cast<std::size_t>(options.voxel_grids);
      report.rms_residual.push_back(
          std::sqrt(sum_r2 / static_cast<double>(std::max<std::size_t>(kept, 1))));
      if (iteration == options.iterations) {
        if (round + 1 < options.association_rounds) report.rms_residual.pop_back();
        break;
      }
      report.range_noise = std::max(1e-4, sigma_estimate);
      const double sigma2 = report.range_noise * report.range_noise;
      const double w = 1 / (sigma2 * options.voxel_grids);
      const PatchTerms terms{returns.points_L,
                             scan_of,
                             scan_pose,
                             R_k,
                             t_k,
                             order,
                             patch_begin,
                             planes,
                             residual,
                             across,
                             active,
                             slot,
                             n_nodes,
                             s,
                             R_CL,
                             {dR[0], dR[1], dR[2]},
                             calib.t_C_L(),
                             w,
                             sigma2};
      in_indexed_halves(2, parallel, [&](int, std::size_t begin, std::size_t end) {
        for (std::size_t index = begin; index < end; ++index) {
          for (std::uint32_t P = part_begin[index]; P < part_begin[index + 1]; ++P) {
            add_patch(terms, P, &parts[index], &solves[P]);
          }
        }
      });
      normal.add(parts[1].normal);
      g += parts[1].g;

      prior.add_to(correction, &normal, &g);
      int solver_iterations = 0;
      const Eigen::VectorXd step = normal.solve(g, 1e-12, &solver_iterations);
      report.solver_iterations.push_back(solver_iterations);
      for (std::size_t n = 0; n < n_nodes; ++n) {
        correction.delta[n] += step.segment<3>(static_cast<Eigen::Index>(6 * n));
        correction.theta[n] += step.segment<3>(static_cast<Eigen::Index>(6 * n + 3));
      }
      correct_scan_poses();
      std::array<double, kNumParams> values = calib.to_array();
      for (int j = 0; j < kCalParams; ++j) {
        if (slot[j] >= 0) values[j] += step[static_cast<Eigen::Index>(6 * n_nodes + slot[j])];
      }
      calib = Calibration::from_array(values);
      for (std::uint32_t P = 0; P < n_patches; ++P) {
        const PatchSolve& solve = solves[P];
        Eigen::VectorXd x(static_cast<Eigen::Index>(solve.columns.size()));
        for (std::size_t c = 0; c < solve.columns.size(); ++c) {
          x[static_cast<Eigen::Index>(c)] = step[solve.columns[c]];
        }
        const Eigen::Vector3d dp =
            solve.llt.matrixU().solve(Eigen::Vector3d(solve.g - solve.C * x));
        Eigen::Vector3d u1, u2;
        tangent_basis(planes[P].normal, &u1, &u2);
        planes[P].centre += dp[0] * planes[P].normal;
        planes[P].normal = (planes[P].normal + dp[1] * u1 + dp[2] * u2).normalized();
      }
    }
  }
  report.result = calib;
  report.correction = std::move(correction);
  report.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - clock_start).count();
  return report;
}

}  // namespace rqecal
