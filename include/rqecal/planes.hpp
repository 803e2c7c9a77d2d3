#pragma once
// Each point's surface normal from its neighbours within a radius: the least principal axis of
// their offsets, for the plane kernel and the plane smear (CostOptions).
#include <Eigen/Core>
#include <vector>

#include "rqecal/geometry.hpp"

namespace rqecal {

struct PlaneOptions {
  // A normal only where the least principal variance is at most this fraction of the middle one
  // (1: wherever the neighbours do not lie on a line).
  double flatness = 1;
  // Research: the flatness test as a ramp, not a step: a normal's weight is 1 where the ratio is
  // at most flatness / softness, 0 where it is at least flatness * softness, and log-linear
  // between, so that a return crossing the threshold moves the cost smoothly (1: a step).
  double softness = 1;
  // A normal only where it is within this angle of the world's vertical (rad; pi / 2: any).
  double max_tilt = kPi / 2;
  // Research: the flatness test (and the weight) from the neighbours within this radius, the
  // normal's direction still from those within plane_normals' radius (0: that radius).
  double test_radius = 0;
};

// A point's surface: the unit normal of its neighbours and how much it counts as a plane, in
// [0, 1] (0, with a zero normal: no plane).
struct SurfaceNormal {
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
  double weight = 0;
};

// The surface normal of each point's neighbours within `radius` (itself excluded), none where
// they are fewer than 5, lie on a line (one scan's), or fail `options`. A uniform grid of cells of
// `radius`, no pair list, so memory stays linear in the points; where the cells' blocks hold more
// than 256 points on average, the neighbours are taken from every m-th point by index (~256 a
// block). Deterministic, the same bits on one thread or two.
std::vector<SurfaceNormal> plane_normals(const std::vector<Eigen::Vector3d>& points, double radius,
                                         const PlaneOptions& options = {});

}  // namespace rqecal
