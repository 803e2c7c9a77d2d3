#include "plane_fit.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>

namespace rqecal {

Plane fit_plane(const std::vector<Eigen::Vector3d>& p, const std::vector<std::uint32_t>& index,
                std::size_t begin, std::size_t end, Eigen::Vector3d* stds) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (std::size_t k = begin; k < end; ++k) mean += p[index[k]];
  mean /= static_cast<double>(end - begin);
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (std::size_t k = begin; k < end; ++k) {
    const Eigen::Vector3d d = p[index[k]] - mean;
    cov += d * d.transpose();
  }
  cov /= static_cast<double>(end - begin);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
  if (stds) *stds = eig.eigenvalues().cwiseMax(0).cwiseSqrt();
  return {mean, eig.eigenvectors().col(0)};
}

void trim_off_plane(const std::vector<Eigen::Vector3d>& p, double trim,
                    std::vector<std::uint32_t>* members) {
  std::vector<double> d;
  for (int pass = 0; pass < 2 && !members->empty(); ++pass) {
    const Plane plane = fit_plane(p, *members, 0, members->size());
    d.clear();
    for (const std::uint32_t i : *members) {
      d.push_back(std::abs(plane.normal.dot(p[i] - plane.centre)));
    }
    std::vector<double> sorted = d;
    const auto middle = sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2);
    std::nth_element(sorted.begin(), middle, sorted.end());
    const double limit = trim * 1.4826 * *middle;
    std::size_t kept = 0;
    for (std::size_t k = 0; k < members->size(); ++k) {
      if (d[k] <= limit) (*members)[kept++] = (*members)[k];
    }
    members->resize(kept);
  }
}

}  // namespace rqecal
