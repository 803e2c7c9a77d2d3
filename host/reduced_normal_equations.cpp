#include "reduced_normal_equations.hpp"

#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>
#include <algorithm>
#include <cmath>

#include "rqecal/error.hpp"

namespace rqecal {

namespace {

// Patches spanning at most this many node columns join the preconditioner exactly: their fill
// stays near the band. The longer ones are left to the iterations.
constexpr std::uint32_t kShortPatchColumns = 48;
constexpr double kTolerance = 1e-10;  // relative residual

}  // namespace

ReducedNormalEquations::ReducedNormalEquations(std::size_t nodes, int global_columns)
    : node_columns_(6 * nodes), globals_(global_columns) {
  clear();
}

void ReducedNormalEquations::clear() {
  band_.assign(node_columns_ * kBand, 0);
  cross_.setZero(static_cast<Eigen::Index>(node_columns_), globals_);
  corner_.setZero(globals_, globals_);
  patches_.clear();
}

void ReducedNormalEquations::add(std::size_t i, std::size_t j, double value) {
  if (i > j) std::swap(i, j);
  if (j < node_columns_) {
    band_[i * kBand + (j - i)] += value;
  } else if (i < node_columns_) {
    cross_(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j - node_columns_)) += value;
  } else {
    const auto a = static_cast<Eigen::Index>(i - node_columns_);
    const auto b = static_cast<Eigen::Index>(j - node_columns_);
    corner_(a, b) += value;
    if (a != b) corner_(b, a) += value;
  }
}

void ReducedNormalEquations::add_outer(const std::uint32_t* col, const double* J, int m, double w) {
  // The node columns come first (ascending); their block goes straight to the band.
  int nodes = 0;
  while (nodes < m && col[nodes] < node_columns_) ++nodes;
  if (nodes > 0 && col[nodes - 1] - col[0] >= kBand) {
    for (int a = 0; a < m; ++a) {
      for (int b = a; b < m; ++b) add(col[a], col[b], w * J[a] * J[b]);
    }
    return;
  }
  for (int a = 0; a < nodes; ++a) {
    const double wa = w * J[a];
    double* row = &band_[col[a] * kBand] - col[a];  // row[j]: A(col[a], j)
    for (int b = a; b < nodes; ++b) row[col[b]] += wa * J[b];
    double* globals = &cross_(static_cast<Eigen::Index>(col[a]), 0);
    for (int b = nodes; b < m; ++b) globals[col[b] - node_columns_] += wa * J[b];
  }
  for (int a = nodes; a < m; ++a) {
    for (int b = a; b < m; ++b) add(col[a], col[b], w * J[a] * J[b]);
  }
}

void ReducedNormalEquations::add(const ReducedNormalEquations& other) {
  if (other.node_columns_ != node_columns_ || other.globals_ != globals_) {
    throw Error("ReducedNormalEquations: adding a system of another size");
  }
  for (std::size_t k = 0; k < band_.size(); ++k) band_[k] += other.band_[k];
  cross_ += other.cross_;
  corner_ += other.corner_;
  patches_.insert(patches_.end(), other.patches_.begin(), other.patches_.end());
}

void ReducedNormalEquations::subtract(const std::vector<std::uint32_t>& columns,
                                      const Eigen::Matrix<double, 3, Eigen::Dynamic>& C) {
  std::uint32_t lo = UINT32_MAX, hi = 0;
  for (const std::uint32_t c : columns) {
    if (c >= node_columns_) continue;
    lo = std::min(lo, c);
    hi = std::max(hi, c);
  }
  patches_.push_back({&columns, &C, lo > hi || hi - lo < kShortPatchColumns});
}

void ReducedNormalEquations::multiply(const Eigen::VectorXd& x, Eigen::VectorXd* y) const {
  y->setZero(x.size());
  const std::size_t n = node_columns_;
  for (std::size_t i = 0; i < n; ++i) {
    const double* row = &band_[i * kBand];
    double sum = row[0] * x[static_cast<Eigen::Index>(i)];
    for (std::size_t d = 1; d < kBand && i + d < n; ++d) {
      sum += row[d] * x[static_cast<Eigen::Index>(i + d)];
      (*y)[static_cast<Eigen::Index>(i + d)] += row[d] * x[static_cast<Eigen::Index>(i)];
    }
    (*y)[static_cast<Eigen::Index>(i)] += sum;
  }
  const auto nodes = static_cast<Eigen::Index>(n);
  y->head(nodes) += cross_ * x.tail(globals_);
  y->tail(globals_) += cross_.transpose() * x.head(nodes) + corner_ * x.tail(globals_);
  Eigen::VectorXd local;
  for (const Patch& patch : patches_) {
    const std::vector<std::uint32_t>& columns = *patch.columns;
    local.resize(static_cast<Eigen::Index>(columns.size()));
    for (std::size_t c = 0; c < columns.size(); ++c) {
      local[static_cast<Eigen::Index>(c)] = x[columns[c]];
    }
    const Eigen::Vector3d Cx = *patch.C * local;
    local.noalias() = patch.C->transpose() * Cx;
    for (std::size_t c = 0; c < columns.size(); ++c) {
      (*y)[columns[c]] -= local[static_cast<Eigen::Index>(c)];
    }
  }
}

Eigen::VectorXd ReducedNormalEquations::solve(const Eigen::VectorXd& g, double ridge,
                                              int* iterations) const {
  const std::size_t n = node_columns_;
  const auto size_x = static_cast<Eigen::Index>(size());
  // S's diagonal, for the ridge.
  Eigen::VectorXd diagonal(size_x);
  for (std::size_t i = 0; i < n; ++i) diagonal[static_cast<Eigen::Index>(i)] = band_[i * kBand];
  diagonal.tail(globals_) = corner_.diagonal();
  for (const Patch& patch : patches_) {
    for (std::size_t c = 0; c < patch.columns->size(); ++c) {
      diagonal[(*patch.columns)[c]] -= patch.C->col(static_cast<Eigen::Index>(c)).squaredNorm();
    }
  }
  const double lift = ridge * diagonal.mean();

  // The preconditioner: A less the short patches (lower triangle), with the same ridge.
  std::vector<Eigen::Triplet<double>> entries;
  entries.reserve(n * kBand + static_cast<std::size_t>(size_x * globals_));
  const auto at = [](std::size_t i) { return static_cast<int>(i); };
  for (std::size_t i = 0; i < n; ++i) {
    entries.emplace_back(at(i), at(i), band_[i * kBand] + lift);
    for (std::size_t d = 1; d < kBand && i + d < n; ++d) {
      if (band_[i * kBand + d] != 0) entries.emplace_back(at(i + d), at(i), band_[i * kBand + d]);
    }
    for (int k = 0; k < globals_; ++k) {
      entries.emplace_back(at(n) + k, at(i), cross_(static_cast<Eigen::Index>(i), k));
    }
  }
  for (int a = 0; a < globals_; ++a) {
    for (int b = 0; b <= a; ++b) {
      entries.emplace_back(at(n) + a, at(n) + b, corner_(a, b) + (a == b ? lift : 0.0));
    }
  }
  for (const Patch& patch : patches_) {
    if (!patch.in_preconditioner) continue;
    const std::vector<std::uint32_t>& columns = *patch.columns;
    const Eigen::MatrixXd CtC = patch.C->transpose() * *patch.C;
    for (std::size_t a = 0; a < columns.size(); ++a) {
      for (std::size_t b = 0; b < columns.size(); ++b) {
        if (columns[a] >= columns[b]) {
          entries.emplace_back(static_cast<int>(columns[a]), static_cast<int>(columns[b]),
                               -CtC(static_cast<Eigen::Index>(a), static_cast<Eigen::Index>(b)));
        }
      }
    }
  }
  Eigen::SparseMatrix<double> M(size_x, size_x);
  M.setFromTriplets(entries.begin(), entries.end());
  entries = {};
  const Eigen::SimplicialLLT<Eigen::SparseMatrix<double>, Eigen::Lower, Eigen::NaturalOrdering<int>>
      preconditioner(M);
  const auto not_positive = [] {
    return Error("plane refinement: the normal equations are not positive definite");
  };
  if (preconditioner.info() != Eigen::Success) throw not_positive();

  Eigen::VectorXd x = Eigen::VectorXd::Zero(size_x), r = g, z = preconditioner.solve(r), p = z, Sp;
  double rz = r.dot(z);
  const double stop = kTolerance * g.norm();
  int k = 0;
  for (; k < 10 * size_x && r.norm() > stop; ++k) {
    multiply(p, &Sp);
    Sp += lift * p;
    const double curvature = p.dot(Sp);
    if (!(curvature > 0)) throw not_positive();
    const double alpha = rz / curvature;
    x += alpha * p;
    r -= alpha * Sp;
    z = preconditioner.solve(r);
    const double rz_next = r.dot(z);
    p = z + (rz_next / rz) * p;
    rz = rz_next;
  }
  if (r.norm() > stop) {
    throw Error("plane refinement: the normal equations' solve did not converge");
  }
  if (iterations) *iterations = k;
  return x;
}

Eigen::MatrixXd ReducedNormalEquations::dense() const {
  const auto size_x = static_cast<Eigen::Index>(size());
  Eigen::MatrixXd S(size_x, size_x);
  Eigen::VectorXd unit = Eigen::VectorXd::Zero(size_x), column;
  for (Eigen::Index j = 0; j < size_x; ++j) {
    unit[j] = 1;
    multiply(unit, &column);
    S.col(j) = column;
    unit[j] = 0;
  }
  return S;
}

}  // namespace rqecal
