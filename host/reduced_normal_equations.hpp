#pragma once
// The plane refinement's normal equations once its patches are eliminated: nodes of 6 columns
// each, then a few global (calibration) columns, and
//   S = A - sum_P C_P^T C_P,
// A banded in the node columns with full rows for the global ones (each residual touches two
// neighbouring nodes and the calibration), each C_P the rank-3 Schur term of one patch. A patch
// seen over the whole log fills S across all its nodes, so S is never formed: it is solved by
// conjugate gradients preconditioned with A less the patches that stay within a few nodes. That
// preconditioner is S plus the long patches' terms, so it is positive definite wherever S is.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace rqecal {

class ReducedNormalEquations {
 public:
  // Node columns within this many of each other may couple directly (two nodes in one residual,
  // second differences over three in a prior).
  static constexpr std::size_t kBand = 13;

  ReducedNormalEquations(std::size_t nodes, int global_columns);

  std::size_t size() const { return node_columns_ + static_cast<std::size_t>(globals_); }
  void clear();  // A = 0, no patches
  // A(i, j) and A(j, i) += value (once on the diagonal); node columns within kBand.
  void add(std::size_t i, std::size_t j, double value);
  // A += w J J^T over the ascending columns col[0 .. m).
  void add_outer(const std::uint32_t* col, const double* J, int m, double w);
  // A += other's A, and other's patches after these (referenced as by subtract): the sum of
  // parts accumulated apart. The sizes must match.
  void add(const ReducedNormalEquations& other);
  // S -= C^T C over `columns` (C: 3 x columns.size()); both are referenced until clear().
  void subtract(const std::vector<std::uint32_t>& columns,
                const Eigen::Matrix<double, 3, Eigen::Dynamic>& C);

  // x with S x = g, S's diagonal raised by `ridge` times its mean. Throws rqecal::Error where S
  // is not positive definite. `iterations` (if given): the conjugate gradient steps it took.
  Eigen::VectorXd solve(const Eigen::VectorXd& g, double ridge, int* iterations = nullptr) const;

  // S itself, dense: for tests.
  Eigen::MatrixXd dense() const;

 private:
  struct Patch {
    const std::vector<std::uint32_t>* columns;
    const Eigen::Matrix<double, 3, Eigen::Dynamic>* C;
    bool in_preconditioner;
  };
  void multiply(const Eigen::VectorXd& x, Eigen::VectorXd* y) const;  // y = S x, unridged

  std::size_t node_columns_;
  int globals_;
  std::vector<double> band_;  // A(i, i + d) at i * kBand + d, node columns
  // A over node rows and global columns, a row's together.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> cross_;
  Eigen::MatrixXd corner_;  // A over the global columns
  std::vector<Patch> patches_;
};

}  // namespace rqecal
