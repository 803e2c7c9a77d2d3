#pragma once
// Points grouped by the voxel they fall in, for the plane refinement's patches.
#include <array>
#include <cstdint>
#include <utility>
#include <vector>

namespace rqecal {

// The group's points (cells[k] the voxel of group[k]) sorted by voxel, x then y then z, then by
// point, as (key, point): equal keys for one voxel. The voxel packed in 64 bits where the group
// spans under 2^21 voxels per axis (all but continental logs), which sorts 16 bytes an entry
// rather than 32; else the voxels' ranks.
void sort_by_voxel(const std::vector<std::array<std::int64_t, 3>>& cells,
                   const std::vector<std::uint32_t>& group,
                   std::vector<std::pair<std::uint64_t, std::uint32_t>>* keyed);

}  // namespace rqecal
