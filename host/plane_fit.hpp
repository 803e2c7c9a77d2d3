#pragma once
// Planes fitted to the plane refinement's patches, and the returns of other surfaces left out.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace rqecal {

struct Plane {
  Eigen::Vector3d centre, normal;
};

// Centre and unit normal (smallest principal axis) of p[index[begin .. end)], and the principal
// stds ascending.
Plane fit_plane(const std::vector<Eigen::Vector3d>& p, const std::vector<std::uint32_t>& index,
                std::size_t begin, std::size_t end, Eigen::Vector3d* stds = nullptr);

// Leaves out of `members` (indices into p, order kept) those farther from their fitted plane than
// `trim` robust stds (1.4826 x the median distance), then fits and trims again.
void trim_off_plane(const std::vector<Eigen::Vector3d>& p, double trim,
                    std::vector<std::uint32_t>* members);

}  // namespace rqecal
