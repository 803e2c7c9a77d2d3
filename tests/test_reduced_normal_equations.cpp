// The plane refinement's reduced normal equations: the matrix they stand for, built here densely
// from the same terms, and their conjugate gradient solve against a dense Cholesky solve.
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <random>

#include "reduced_normal_equations.hpp"
#include "rqecal/error.hpp"

namespace rqecal {
namespace {

struct Problem {
  Eigen::MatrixXd S;  // built densely
  std::vector<std::vector<std::uint32_t>> columns;
  std::vector<Eigen::Matrix<double, 3, Eigen::Dynamic>> C;
};

// Residuals over two neighbouring nodes and the global columns, a second-difference prior, and
// patches whose Schur terms come from their own residuals (short ones over two nodes, long ones
// over every fifth node), so that S is what the refinement would build.
Problem build(std::size_t nodes, int globals, ReducedNormalEquations* normal) {
  std::mt19937 rng(7);
  std::normal_distribution<double> normal_draw;
  const std::size_t n_x = 6 * nodes + static_cast<std::size_t>(globals);
  Problem problem;
  problem.S = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(n_x), static_cast<Eigen::Index>(n_x));
  std::vector<std::uint32_t> col;
  std::vector<double> J;
  const auto residual = [&](std::size_t node, Eigen::Vector3d* Jp) {
    col.clear();
    J.clear();
    for (std::uint32_t c = 0; c < 12; ++c) col.push_back(static_cast<std::uint32_t>(6 * node) + c);
    for (int k = 0; k < globals; ++k) col.push_back(static_cast<std::uint32_t>(6 * nodes) + k);
    for (std::size_t k = 0; k < col.size(); ++k) J.push_back(normal_draw(rng));
    if (Jp) *Jp = Eigen::Vector3d(normal_draw(rng), normal_draw(rng), normal_draw(rng));
  };
  const auto add_dense = [&](double w) {
    for (std::size_t a = 0; a < col.size(); ++a) {
      for (std::size_t b = 0; b < col.size(); ++b) problem.S(col[a], col[b]) += w * J[a] * J[b];
    }
  };
  for (std::size_t node = 0; node + 1 < nodes; ++node) {
    for (int k = 0; k < 20; ++k) {
      residual(node, nullptr);
      normal->add_outer(col.data(), J.data(), static_cast<int>(col.size()), 2.0);
      add_dense(2.0);
    }
  }
  for (std::size_t i = 0; i + 12 < 6 * nodes; ++i) {
    normal->add(i, i + 12, 0.5);  // as a second difference's corner
    normal->add(i + 6, i, -1.0);  // given the other way round
    problem.S(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i + 12)) += 0.5;
    problem.S(static_cast<Eigen::Index>(i + 12), static_cast<Eigen::Index>(i)) += 0.5;
    problem.S(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i + 6)) -= 1.0;
    problem.S(static_cast<Eigen::Index>(i + 6), static_cast<Eigen::Index>(i)) -= 1.0;
  }
  for (std::size_t i = 0; i < 6 * nodes; ++i) {
    normal->add(i, i, 50.0);
    problem.S(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i)) += 50.0;
  }
  // Each patch: its residuals' information on the nodes comes in A above (as the refinement
  // accumulates it), its own 3 x 3 block A_p and coupling B, then S -= B^T A_p^-1 B.
  const std::size_t patches = 12;
  problem.columns.resize(patches);
  problem.C.resize(patches);
  for (std::size_t P = 0; P < patches; ++P) {
    std::vector<int> local(n_x, -1);
    std::vector<Eigen::Vector3d> B;
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    const bool is_long = P % 2 == 1;
    for (std::size_t node = P % 3; node + 1 < nodes; node += is_long ? 5 : nodes) {
      for (int k = 0; k < 8; ++k) {
        Eigen::Vector3d Jp;
        residual(node, &Jp);
        normal->add_outer(col.data(), J.data(), static_cast<int>(col.size()), 1.0);
        add_dense(1.0);
        for (std::size_t a = 0; a < col.size(); ++a) {
          int& l = local[col[a]];
          if (l < 0) {
            l = static_cast<int>(problem.columns[P].size());
            problem.columns[P].push_back(col[a]);
            B.push_back(Eigen::Vector3d::Zero());
          }
          B[static_cast<std::size_t>(l)] += J[a] * Jp;
        }
        A += Jp * Jp.transpose();
      }
    }
    const Eigen::LLT<Eigen::Matrix3d> llt(A);
    Eigen::Matrix<double, 3, Eigen::Dynamic>& C = problem.C[P];
    C.resize(3, static_cast<Eigen::Index>(B.size()));
    for (std::size_t c = 0; c < B.size(); ++c) C.col(static_cast<Eigen::Index>(c)) = B[c];
    llt.matrixL().solveInPlace(C);
    const Eigen::MatrixXd CtC = C.transpose() * C;
    for (std::size_t a = 0; a < B.size(); ++a) {
      for (std::size_t b = 0; b < B.size(); ++b) {
        problem.S(problem.columns[P][a], problem.columns[P][b]) -=
            CtC(static_cast<Eigen::Index>(a), static_cast<Eigen::Index>(b));
      }
    }
  }
  for (std::size_t P = 0; P < patches; ++P) normal->subtract(problem.columns[P], problem.C[P]);
  return problem;
}

TEST(ReducedNormalEquations, StandForTheDenseMatrix) {
  ReducedNormalEquations normal(40, 7);
  const Problem problem = build(40, 7, &normal);
  const Eigen::MatrixXd S = normal.dense();
  EXPECT_LE((S - problem.S).cwiseAbs().maxCoeff(), 1e-9 * problem.S.cwiseAbs().maxCoeff());
}

TEST(ReducedNormalEquations, AddPartsAccumulatedApart) {
  ReducedNormalEquations whole(40, 7), part(40, 7);
  const Problem first = build(40, 7, &whole);
  const Problem second = build(40, 7, &part);  // the same terms again: S twice
  whole.add(part);
  const Eigen::MatrixXd S = whole.dense();
  EXPECT_LE((S - 2 * first.S).cwiseAbs().maxCoeff(), 1e-9 * first.S.cwiseAbs().maxCoeff());
  ReducedNormalEquations other(39, 7);
  EXPECT_THROW(whole.add(other), Error);
}

TEST(ReducedNormalEquations, SolveAsADenseCholesky) {
  for (const double ridge : {0.0, 1e-6}) {
    ReducedNormalEquations normal(40, 7);
    Problem problem = build(40, 7, &normal);
    std::mt19937 rng(3);
    std::normal_distribution<double> draw;
    Eigen::VectorXd g(problem.S.rows());
    for (Eigen::Index i = 0; i < g.size(); ++i) g[i] = draw(rng);
    int iterations = 0;
    const Eigen::VectorXd x = normal.solve(g, ridge, &iterations);
    problem.S.diagonal().array() += ridge * problem.S.diagonal().mean();
    const Eigen::VectorXd expected = problem.S.llt().solve(g);
    EXPECT_LE((x - expected).norm(), 1e-8 * expected.norm()) << "ridge " << ridge;
    EXPECT_GT(iterations, 1);  // the long patches are left to the iterations
    EXPECT_LT(iterations, static_cast<int>(g.size()));
  }
}

TEST(ReducedNormalEquations, RefuseAMatrixThatIsNotPositiveDefinite) {
  ReducedNormalEquations normal(3, 2);
  for (std::size_t i = 0; i < normal.size(); ++i) normal.add(i, i, 1.0);
  normal.add(0, 1, 2.0);  // [[1, 2], [2, 1]] has a negative eigenvalue
  EXPECT_THROW(normal.solve(Eigen::VectorXd::Ones(static_cast<Eigen::Index>(normal.size())), 0),
               Error);
}

}  // namespace
}  // namespace rqecal
