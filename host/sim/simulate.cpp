#include "rqecal/simulate.hpp"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "rqecal/error.hpp"

namespace rqecal {
namespace {

using Eigen::Matrix3d;
using Eigen::Vector2d;
using Eigen::Vector3d;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kTwoPi = 2 * kPi;
constexpr double kHitEps = 1e-9;    // a hit must lie this far along the beam, m
constexpr int kMaxBeams = 100000;   // per scan; guards against a beam_step typed in degrees
// A log's most returns and poses: an hour of a 961-beam 40 Hz lidar is 1.4e8 returns, a day at
// 100 Hz 8.6e6 poses. Beyond them a typed rate or duration would fill the memory for hours.
constexpr double kMaxReturns = 1.5e8, kMaxPoses = 1e7;
constexpr double kMaxTimeOffset = 100;  // s; the poses run past each end of the log by it
constexpr double kClearance = 1.5;  // m between the platform's reach and the geometry

// ---- Random numbers ----

// std::mt19937 and std::seed_seq are specified to the bit, the std distributions are not: drawing
// through this class gives a seed the same log with any standard library.
class Rng {
 public:
  Rng(std::uint32_t seed, std::uint32_t stream) {
    std::seed_seq seq{seed, stream};
    gen_.seed(seq);
  }

  // Uniform in [0, 1), 53 random bits.
  double uniform() {
    const double a = static_cast<double>(gen_() >> 5);
    const double b = static_cast<double>(gen_() >> 6);
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0);
  }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }

  // Standard normal by Box-Muller; the second value of a pair serves the next call.
  double normal() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    const double radius = std::sqrt(-2.0 * std::log(1.0 - uniform()));  // 1 - u in (0, 1]
    const double angle = kTwoPi * uniform();
    spare_ = radius * std::sin(angle);
    has_spare_ = true;
    return radius * std::cos(angle);
  }

  double sign() { return (gen_() >> 31) != 0 ? 1.0 : -1.0; }

 private:
  std::mt19937 gen_;
  double spare_ = 0;
  bool has_spare_ = false;
};

// One stream per use, so that the true motion stays the same when only noise levels change (the
// tests compare noisy and noise-free runs of one seed).
constexpr std::uint32_t kMotionStream = 1;
constexpr std::uint32_t kPoseNoiseStream = 2;
constexpr std::uint32_t kRangeNoiseStream = 3;
constexpr std::uint32_t kInitialStream = 4;
// The worlds are fixed: their random layouts come from this seed, never from the options'.
constexpr std::uint32_t kWorldSeed = 20240611;

// ---- Primitives ----

struct HalfSpace {
  Vector3d n;  // unit
  double d;    // n . x <= d
};

// Convex polyhedron: the intersection of its faces' half-spaces.
struct Polyhedron {
  std::vector<HalfSpace> faces;
};

// Vertical cylinder with flat caps.
struct Cylinder {
  Vector2d axis;
  double radius, z_min, z_max;
};

struct Sphere {
  Vector3d centre;
  double radius;
};

// Infinite plane n . x = d, hit from either side.
struct Plane {
  Vector3d n;  // unit
  double d;
};

struct Aabb {
  Vector3d lo, hi;
};

enum class Kind { kPolyhedron, kCylinder, kSphere };

// A bounded primitive with the box that culls it.
struct Shape {
  Kind kind;
  int index;  // into the World's vector of that kind
  Aabb box;
};

struct World {
  Vector3d centre{0, 0, 0};  // the platform's mean position, in free space
  std::vector<Plane> planes;
  std::vector<Polyhedron> polyhedra;
  std::vector<Cylinder> cylinders;
  std::vector<Sphere> spheres;
  std::vector<Shape> shapes;

  void add_plane(const Vector3d& n, double d) { planes.push_back({n.normalized(), d / n.norm()}); }

  // Vertical prism over a convex polygon given in either winding.
  void add_prism(std::vector<Vector2d> polygon, double z_min, double z_max) {
    double area2 = 0;
    for (std::size_t i = 0; i < polygon.size(); ++i) {
      const Vector2d& a = polygon[i];
      const Vector2d& b = polygon[(i + 1) % polygon.size()];
      area2 += a.x() * b.y() - b.x() * a.y();
    }
    if (area2 < 0) std::reverse(polygon.begin(), polygon.end());
    Polyhedron p;
    Aabb box{{kInf, kInf, z_min}, {-kInf, -kInf, z_max}};
    for (std::size_t i = 0; i < polygon.size(); ++i) {
      const Vector2d& a = polygon[i];
      const Vector2d& b = polygon[(i + 1) % polygon.size()];
      // Outward normal of a counter-clockwise edge; exact for axis-aligned edges.
      const Vector2d edge = b - a;
      const double length = edge.norm();
      const Vector3d n(edge.y() / length, -edge.x() / length, 0);
      p.faces.push_back({n, n.x() * a.x() + n.y() * a.y()});
      box.lo.head<2>() = box.lo.head<2>().cwiseMin(a);
      box.hi.head<2>() = box.hi.head<2>().cwiseMax(a);
    }
    p.faces.push_back({Vector3d(0, 0, 1), z_max});
    p.faces.push_back({Vector3d(0, 0, -1), -z_min});
    shapes.push_back({Kind::kPolyhedron, static_cast<int>(polyhedra.size()), box});
    polyhedra.push_back(std::move(p));
  }

  void add_box(const Vector3d& lo, const Vector3d& hi) {
    add_prism({{lo.x(), lo.y()}, {hi.x(), lo.y()}, {hi.x(), hi.y()}, {lo.x(), hi.y()}}, lo.z(),
              hi.z());
  }

  // Box with half extents (half_x, half_y) along its own axes, turned by yaw about z.
  void add_turned_box(const Vector2d& middle, double half_x, double half_y, double yaw,
                      double z_min, double z_max) {
    const Eigen::Rotation2Dd R(yaw);
    add_prism({middle + R * Vector2d(-half_x, -half_y), middle + R * Vector2d(half_x, -half_y),
               middle + R * Vector2d(half_x, half_y), middle + R * Vector2d(-half_x, half_y)},
              z_min, z_max);
  }

  void add_cylinder(const Vector2d& axis, double radius, double z_min, double z_max) {
    const Vector3d r(radius, radius, 0);
    const Aabb box{Vector3d(axis.x(), axis.y(), z_min) - r,
                   Vector3d(axis.x(), axis.y(), z_max) + r};
    shapes.push_back({Kind::kCylinder, static_cast<int>(cylinders.size()), box});
    cylinders.push_back({axis, radius, z_min, z_max});
  }

  void add_sphere(const Vector3d& middle, double radius) {
    const Aabb box{middle.array() - radius, middle.array() + radius};
    shapes.push_back({Kind::kSphere, static_cast<int>(spheres.size()), box});
    spheres.push_back({middle, radius});
  }
};

// ---- Exact ray intersections ----
// Each clip returns the interval [t0, t1] of the ray o + t u (|u| = 1) inside a convex primitive,
// or false when the ray misses it.

bool clip(const Polyhedron& p, const Vector3d& o, const Vector3d& u, double* t0, double* t1) {
  double lo = -kInf, hi = kInf;
  for (const HalfSpace& f : p.faces) {  // Cyrus-Beck
    const double den = f.n.dot(u);
    const double num = f.d - f.n.dot(o);
    if (den == 0) {
      if (num < 0) return false;  // parallel and outside
      continue;
    }
    const double t = num / den;
    if (den < 0) {
      lo = std::max(lo, t);  // entering
    } else {
      hi = std::min(hi, t);  // leaving
    }
    if (lo > hi) return false;
  }
  *t0 = lo;
  *t1 = hi;
  return true;
}

bool clip(const Cylinder& c, const Vector3d& o, const Vector3d& u, double* t0, double* t1) {
  // Between the caps.
  double lo = -kInf, hi = kInf;
  if (u.z() == 0) {
    if (o.z() < c.z_min || o.z() > c.z_max) return false;
  } else {
    lo = (c.z_min - o.z()) / u.z();
    hi = (c.z_max - o.z()) / u.z();
    if (lo > hi) std::swap(lo, hi);
  }
  // Within the radius: a t^2 + 2 b t + k <= 0.
  const double px = o.x() - c.axis.x(), py = o.y() - c.axis.y();
  const double a = u.x() * u.x() + u.y() * u.y();
  const double b = px * u.x() + py * u.y();
  const double k = px * px + py * py - c.radius * c.radius;
  if (a == 0) {
    if (k > 0) return false;  // vertical beam outside the radius
  } else {
    const double disc = b * b - a * k;
    if (disc < 0) return false;
    const double root = std::sqrt(disc);
    lo = std::max(lo, (-b - root) / a);
    hi = std::min(hi, (-b + root) / a);
  }
  if (lo > hi) return false;
  *t0 = lo;
  *t1 = hi;
  return true;
}

bool clip(const Sphere& s, const Vector3d& o, const Vector3d& u, double* t0, double* t1) {
  const Vector3d oc = o - s.centre;
  const double b = oc.dot(u);
  const double disc = b * b - (oc.squaredNorm() - s.radius * s.radius);
  if (disc < 0) return false;
  const double root = std::sqrt(disc);
  *t0 = -b - root;
  *t1 = -b + root;
  return true;
}

// The first surface point ahead: the entry, or the exit when the ray starts inside (the room).
double first_hit(double t0, double t1) {
  if (t0 > kHitEps) return t0;
  if (t1 > kHitEps) return t1;
  return kInf;
}

double hit(const Plane& p, const Vector3d& o, const Vector3d& u) {
  const double den = p.n.dot(u);
  if (den == 0) return kInf;
  const double t = (p.d - p.n.dot(o)) / den;
  return t > kHitEps ? t : kInf;
}

double hit(const World& world, const Shape& shape, const Vector3d& o, const Vector3d& u) {
  double t0 = 0, t1 = 0;
  bool ok = false;
  switch (shape.kind) {
    case Kind::kPolyhedron:
      ok = clip(world.polyhedra[shape.index], o, u, &t0, &t1);
      break;
    case Kind::kCylinder:
      ok = clip(world.cylinders[shape.index], o, u, &t0, &t1);
      break;
    case Kind::kSphere:
      ok = clip(world.spheres[shape.index], o, u, &t0, &t1);
      break;
  }
  return ok ? first_hit(t0, t1) : kInf;
}

// ---- Casting a scan ----

// Casts the beams of one scan. Per scan, each shape is culled by range and by the scan plane and
// filed in the bins of beams that can meet its box, so a beam tests only a few shapes. The culling
// is conservative: the ranges are those of testing every primitive.
class ScanCaster {
 public:
  ScanCaster(const World& world, int num_beams, double angle_min, double beam_step,
             double range_max)
      : world_(world),
        num_beams_(num_beams),
        angle_min_(angle_min),
        beam_step_(beam_step),
        range_max_(range_max),
        bins_((num_beams + kBeamsPerBin - 1) / kBeamsPerBin) {
    cos_.resize(num_beams);
    sin_.resize(num_beams);
    for (int i = 0; i < num_beams; ++i) {
      const double a = angle_min + static_cast<double>(i) * beam_step;  // as LidarLog::add
      cos_[i] = std::cos(a);
      sin_[i] = std::sin(a);
    }
  }

  // The lidar's pose for the next beams: R_G_L and its origin in G.
  void set_pose(const Matrix3d& R_G_L, const Vector3d& o_G) {
    o_ = o_G;
    x_ = R_G_L.col(0);
    y_ = R_G_L.col(1);
    for (std::vector<int>& bin : bins_) bin.clear();
    for (int s = 0; s < static_cast<int>(world_.shapes.size()); ++s) {
      double lo = 0, hi = 0;
      switch (sector(world_.shapes[s].box, R_G_L, &lo, &hi)) {
        case Sector::kNone:
          break;
        case Sector::kAll:
          for (std::vector<int>& bin : bins_) bin.push_back(s);
          break;
        case Sector::kSome:
          file(s, lo, hi);
          break;
      }
    }
  }

  // Distance along beam i to the nearest surface, +inf if none.
  double cast(int i) const {
    const Vector3d u = cos_[i] * x_ + sin_[i] * y_;
    double best = kInf;
    for (const Plane& p : world_.planes) best = std::min(best, hit(p, o_, u));
    for (int s : bins_[i / kBeamsPerBin])
      best = std::min(best, hit(world_, world_.shapes[s], o_, u));
    return best;
  }

 private:
  static constexpr int kBeamsPerBin = 8;
  enum class Sector { kNone, kAll, kSome };

  // The beam angles (relative to angle_min, radians) under which the scan plane sees the box.
  Sector sector(const Aabb& box, const Matrix3d& R_G_L, double* lo, double* hi) const {
    const Vector3d gap = (box.lo - o_).cwiseMax(o_ - box.hi).cwiseMax(0.0);
    if (gap.norm() > range_max_) return Sector::kNone;  // any hit would be no return
    std::array<Vector3d, 8> c;                          // corners in L
    for (int i = 0; i < 8; ++i) {
      const Vector3d corner((i & 1) ? box.hi.x() : box.lo.x(), (i & 2) ? box.hi.y() : box.lo.y(),
                            (i & 4) ? box.hi.z() : box.lo.z());
      c[i] = R_G_L.transpose() * (corner - o_);
    }
    // The plane z_L = 0 cuts the box in a convex polygon; these are its vertices.
    std::array<Vector2d, 20> p;
    int n = 0;
    for (int i = 0; i < 8; ++i) {
      if (c[i].z() == 0) p[n++] = c[i].head<2>();
      for (int bit = 1; bit < 8; bit <<= 1) {
        if (i & bit) continue;
        const Vector3d& a = c[i];
        const Vector3d& b = c[i | bit];
        if ((a.z() < 0 && b.z() > 0) || (a.z() > 0 && b.z() < 0)) {
          p[n++] = (a + (a.z() / (a.z() - b.z())) * (b - a)).head<2>();
        }
      }
    }
    if (n == 0) return Sector::kNone;
    for (int k = 0; k < n; ++k) {
      if (p[k].squaredNorm() < 1e-18) return Sector::kAll;
    }
    const double ref = std::atan2(p[0].y(), p[0].x());
    double min_rel = 0, max_rel = 0;
    for (int k = 1; k < n; ++k) {
      double rel = std::atan2(p[k].y(), p[k].x()) - ref;
      if (rel > kPi) rel -= kTwoPi;
      if (rel <= -kPi) rel += kTwoPi;
      min_rel = std::min(min_rel, rel);
      max_rel = std::max(max_rel, rel);
    }
    // A polygon that surrounds the lidar spans half a turn or more.
    if (max_rel - min_rel > kPi - 1e-6) return Sector::kAll;
    *lo = ref + min_rel - angle_min_;
    *hi = ref + max_rel - angle_min_;
    return Sector::kSome;
  }

  void file(int shape, double lo, double hi) {
    constexpr double kMargin = 1e-6;  // rad; beam angles and atan2 differ in the last bits
    const double turns = std::floor(lo / kTwoPi) * kTwoPi;
    lo -= turns;
    hi -= turns;
    for (int k = -1; k <= 1; ++k) {  // a full-circle scan can see a box across angle_min
      const double a = lo + k * kTwoPi - kMargin, b = hi + k * kTwoPi + kMargin;
      const int i0 = std::max(0, static_cast<int>(std::ceil(a / beam_step_)));
      const int i1 = std::min(num_beams_ - 1, static_cast<int>(std::floor(b / beam_step_)));
      if (i0 > i1) continue;
      for (int bin = i0 / kBeamsPerBin; bin <= i1 / kBeamsPerBin; ++bin) {
        bins_[bin].push_back(shape);
      }
    }
  }

  const World& world_;
  int num_beams_;
  double angle_min_, beam_step_, range_max_;
  std::vector<double> cos_, sin_;
  std::vector<std::vector<int>> bins_;
  Vector3d o_{0, 0, 0}, x_{1, 0, 0}, y_{0, 1, 0};
};

// ---- Environments ----
// After the worlds of the paper (Simple Room, Underground Parking Lot, Plane City, Quadratic
// Forest, Triangle Array). Surfaces face many ways so that every calibration axis is observed.
// tests/test_simulate.cpp knows the room and the landmarks of forest and triangles: keep them.

World make_room() {
  World w;
  w.centre = {0, 0, 1.2};
  w.add_box({-5, -4, 0}, {5, 4, 3});          // walls, floor, ceiling: seen from inside
  w.add_box({-3, 3.4, 0}, {-1, 4, 2});        // bookshelf
  w.add_box({1.5, -4, 0}, {3.5, -3.2, 0.8});  // desk
  w.add_box({4.4, 0.5, 0}, {5, 2, 1.5});      // cabinet
  w.add_box({-5, 0.5, 0}, {-4.2, 2.5, 0.6});  // sofa
  w.add_box({-4, -2, 0}, {-3.6, -1.6, 3});    // pillar
  return w;
}

World make_parking() {
  World w;
  w.centre = {0, 0, 1.2};
  w.add_box({-15, -10, 0}, {15, 10, 2.6});  // the hall, seen from inside
  for (double x : {-13.0, -8.0, -3.0, 3.0, 8.0, 13.0}) {
    for (double y : {-3.5, 3.5}) w.add_box({x - 0.3, y - 0.3, 0}, {x + 0.3, y + 0.3, 2.6});
  }
  w.add_box({-15, 5.6, 2.2}, {15, 6.2, 2.6});  // ducts under the ceiling
  w.add_box({-15, -6.2, 2.2}, {15, -5.6, 2.6});
  w.add_box({12, -10, 0}, {15, -7, 2.6});  // stairwell
  // Cars in bays along both walls, the aisle between the pillar rows left free.
  Rng rng(kWorldSeed, 2);
  for (double side : {-1.0, 1.0}) {
    for (int i = 0; i < 12; ++i) {
      const double x = -13.2 + 2.4 * i;
      const bool parked = rng.uniform() < 0.75;
      const double yaw = rng.uniform(deg2rad(-6), deg2rad(6));
      const double y = side * (6.9 + rng.uniform(-0.2, 0.2));
      const double body = rng.uniform(0.9, 1.1);
      const double cabin = body + rng.uniform(0.4, 0.55);
      if (!parked || (side < 0 && x > 11)) continue;     // the stairwell's corner
      w.add_turned_box({x, y}, 0.9, 2.3, yaw, 0, body);  // 1.8 m wide along x
      w.add_turned_box({x, y}, 0.8, 1.2, yaw, body, cabin);
    }
  }
  return w;
}

World make_plane_city() {
  World w;
  w.centre = {0, 0, 1.5};
  w.add_plane({0, 0, 1}, 0);  // ground
  // Two 12 m avenues cross at the centre; 10 x 10 m blocks beyond them, split in 5 m lots.
  Rng rng(kWorldSeed, 3);
  for (double sx : {-1.0, 1.0}) {
    for (double sy : {-1.0, 1.0}) {
      for (double bx : {6.0, 22.0}) {
        for (double by : {6.0, 22.0}) {
          for (int i = 0; i < 2; ++i) {
            for (int j = 0; j < 2; ++j) {
              const Vector2d lot(sx * (bx + 2.5 + 5 * i), sy * (by + 2.5 + 5 * j));
              const bool built = rng.uniform() < 0.85;
              const double half_x = rng.uniform(1.4, 2.0), half_y = rng.uniform(1.4, 2.0);
              const double yaw = rng.uniform(deg2rad(-15), deg2rad(15));
              const double height = rng.uniform(3, 18);
              if (built) w.add_turned_box(lot, half_x, half_y, yaw, 0, height);
            }
          }
        }
      }
    }
  }
  // Lamp posts along the avenues.
  for (double s : {-1.0, 1.0}) {
    for (double d : {-25.0, -15.0, -9.0, 9.0, 15.0, 25.0}) {
      w.add_cylinder({d, s * 5.5}, 0.1, 0, 5);
      w.add_cylinder({s * 5.5, d}, 0.1, 0, 5);
    }
  }
  return w;
}

bool near_any(const Vector2d& p, const std::vector<Vector2d>& others, double distance) {
  for (const Vector2d& q : others) {
    if ((p - q).norm() < distance) return true;
  }
  return false;
}

World make_forest() {
  World w;
  w.centre = {0, 0, 1.2};
  w.add_plane({0, 0, 1}, 0);  // ground
  // Landmarks at fixed places, for the tests' hand-computed ranges.
  w.add_cylinder({5, 0}, 0.3, 0, 8);    // trunk
  w.add_sphere({0, -6, 0.6}, 1.0);      // boulder
  w.add_cylinder({0, 5}, 0.5, 0, 1.0);  // stump
  const std::vector<Vector2d> landmarks = {{5, 0}, {0, -6}, {0, 5}};
  // Trunks (with a crown when far enough not to hang over the platform) and bushes, kept out of
  // the clearing and away from the landmarks.
  Rng rng(kWorldSeed, 4);
  std::vector<Vector2d> trees;
  for (int attempt = 0; attempt < 5000 && trees.size() < 140; ++attempt) {
    const Vector2d p(rng.uniform(-24, 24), rng.uniform(-24, 24));
    const double radius = rng.uniform(0.15, 0.4);
    const double height = rng.uniform(5, 12);
    const double crown = rng.uniform(1.2, 2.2);
    if (p.norm() > 24 || p.norm() < 5.5) continue;
    if (near_any(p, landmarks, 2.5) || near_any(p, trees, 1.8)) continue;
    trees.push_back(p);
    w.add_cylinder(p, radius, 0, height);
    if (p.norm() >= 7) w.add_sphere({p.x(), p.y(), height}, crown);
  }
  std::vector<Vector2d> bushes;
  for (int attempt = 0; attempt < 5000 && bushes.size() < 25; ++attempt) {
    const Vector2d p(rng.uniform(-22, 22), rng.uniform(-22, 22));
    const double radius = rng.uniform(0.4, 1.0);
    if (p.norm() > 22 || p.norm() < 6) continue;
    if (near_any(p, landmarks, 2.5) || near_any(p, trees, radius + 0.5) ||
        near_any(p, bushes, 2.5)) {
      continue;
    }
    bushes.push_back(p);
    w.add_sphere({p.x(), p.y(), 0.3 * radius}, radius);
  }
  return w;
}

World make_triangles() {
  World w;
  w.centre = {0, 0, 1.2};
  w.add_plane({0, 0, 1}, 0);  // ground
  // Landmarks: one face square to +x at x = 5, one slanted face crossing +y at y = 5.5.
  w.add_prism({{5, -1}, {5, 1}, {7, 0}}, 0, 2.5);
  w.add_prism({{-1, 5}, {1, 6}, {-1, 7}}, 0, 2.5);
  const std::vector<Vector2d> landmarks = {{17.0 / 3, 0}, {-1.0 / 3, 6}};
  // A jittered 4.5 m array of triangular prisms of varied shape, turn and height.
  Rng rng(kWorldSeed, 5);
  for (int gx = -5; gx <= 5; ++gx) {
    for (int gy = -5; gy <= 5; ++gy) {
      const Vector2d c(4.5 * gx + rng.uniform(-0.6, 0.6), 4.5 * gy + rng.uniform(-0.6, 0.6));
      const double radius = rng.uniform(0.6, 1.5);
      const double yaw = rng.uniform(0, kTwoPi);
      const double a1 = rng.uniform(deg2rad(-15), deg2rad(15));
      const double a2 = rng.uniform(deg2rad(-15), deg2rad(15));
      const double height = rng.uniform(1.0, 4.0);
      if (c.norm() < 6 || c.norm() > 24 || near_any(c, landmarks, 3.5)) continue;
      std::vector<Vector2d> v;
      for (double a : {yaw, yaw + kTwoPi / 3 + a1, yaw + 2 * kTwoPi / 3 + a2}) {
        v.push_back(c + radius * Vector2d(std::cos(a), std::sin(a)));
      }
      w.add_prism(v, 0, height);
    }
  }
  return w;
}

struct EnvInfo {
  const char* name;
  World (*make)();
  // Largest motion_translation + |t_C_L| (m) that keeps kClearance between the platform's
  // reach and the geometry, horizontally.
  double max_reach;
};

const std::array<EnvInfo, 5> kEnvs = {{
    {"room", make_room, 3.2 - kClearance},  // desk face at y = -3.2
    {"parking", make_parking, 1.8},         // pillar corners at (+-2.7, +-3.2)
    {"plane_city", make_plane_city, 3.0},   // lamp posts at 5.4, blocks at 6
    {"forest", make_forest, 2.2},           // trunks beyond 5.1 m, any direction
    {"triangles", make_triangles, 2.0},     // prisms beyond 4.5 m, any direction
}};

const EnvInfo* find_env(const std::string& name) {
  for (const EnvInfo& e : kEnvs) {
    if (name == e.name) return &e;
  }
  return nullptr;
}

// ---- Motion ----

struct Sinusoids {
  std::array<double, 3> amplitude{}, frequency{}, phase{};

  double operator()(double t) const {
    double v = 0;
    for (int i = 0; i < 3; ++i) v += amplitude[i] * std::sin(kTwoPi * frequency[i] * t + phase[i]);
    return v;
  }
};

// The amplitudes sum to peak: the axis stays within +-peak and comes near it when phases align.
Sinusoids draw_sinusoids(Rng* rng, double peak) {
  Sinusoids s;
  std::array<double, 3> weight{};
  double sum = 0;
  for (double& w : weight) {
    w = rng->uniform(0.5, 1.0);
    sum += w;
  }
  for (int i = 0; i < 3; ++i) {
    s.amplitude[i] = peak * weight[i] / sum;
    s.frequency[i] = rng->uniform(0.05, 0.5);  // Hz
    s.phase[i] = rng->uniform(0, kTwoPi);
  }
  return s;
}

// The true platform motion T_G_C(T) about the world's centre.
class Motion {
 public:
  Motion(const SimOptions& options, const Vector3d& centre) : centre_(centre) {
    Rng rng(options.seed, kMotionStream);
    const double a = options.motion_translation, b = options.motion_rotation;
    const std::array<double, 6> peaks = {a, a, a / 3, b, b, 4 * b};  // x y z roll pitch yaw
    for (int i = 0; i < 6; ++i) axes_[i] = draw_sinusoids(&rng, peaks[i]);
  }

  void at(double t, Matrix3d* R_G_C, Vector3d* t_G_C) const {
    *t_G_C = centre_ + Vector3d(axes_[0](t), axes_[1](t), axes_[2](t));
    *R_G_C = rotation_from_rpy(axes_[3](t), axes_[4](t), axes_[5](t));
  }

 private:
  Vector3d centre_;
  std::array<Sinusoids, 6> axes_;
};

std::string num(double v) {
  std::ostringstream s;
  s.precision(10);
  s << v;
  return s.str();
}

bool positive(double v) { return std::isfinite(v) && v > 0; }
bool non_negative(double v) { return std::isfinite(v) && v >= 0; }

// Subtracts from a sequence its Gaussian moving average of std `width` samples (truncated at 4
// std, renormalised at the ends): the white noise keeps only what lies above the average's band.
void remove_slow_part(double width, std::vector<Eigen::Vector3d>* v) {
  const long n = static_cast<long>(v->size()), half = static_cast<long>(std::ceil(4 * width));
  std::vector<double> w(static_cast<std::size_t>(half + 1));
  for (long k = 0; k <= half; ++k) w[k] = std::exp(-0.5 * (k / width) * (k / width));
  std::vector<Eigen::Vector3d> slow(v->size());
  for (long i = 0; i < n; ++i) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    double total = 0;
    for (long j = std::max(0L, i - half); j <= std::min(n - 1, i + half); ++j) {
      sum += w[std::abs(i - j)] * (*v)[j];
      total += w[std::abs(i - j)];
    }
    slow[i] = sum / total;
  }
  for (long i = 0; i < n; ++i) (*v)[i] -= slow[i];
}

}  // namespace

bool SimOptions::IsValid(std::string* why) const {
  const auto fail = [why](const std::string& message) {
    if (why != nullptr) *why = message;
    return false;
  };
  const EnvInfo* info = find_env(env);
  if (info == nullptr) {
    std::string known;
    for (const EnvInfo& e : kEnvs) known += std::string(known.empty() ? "" : ", ") + e.name;
    return fail("env: unknown environment '" + env + "' (known: " + known + ")");
  }
  if (!positive(duration)) return fail("duration must be > 0 s, got " + num(duration));
  if (!positive(lidar_rate)) return fail("lidar_rate must be > 0 Hz, got " + num(lidar_rate));
  if (!positive(field_of_view) || field_of_view > kTwoPi + 1e-9) {
    return fail("field_of_view must be in (0, 360] deg, got " + num(field_of_view * 180 / kPi) +
                " deg");
  }
  if (!positive(beam_step)) return fail("beam_step must be > 0 rad, got " + num(beam_step));
  if (beam_step > field_of_view / 2) {
    return fail("beam_step must be at most half the field of view (three beams a scan)");
  }
  if (field_of_view / beam_step >= kMaxBeams) {
    return fail("beam_step " + num(beam_step) + " rad gives more than " +
                std::to_string(kMaxBeams) + " beams per scan (radians, not degrees?)");
  }
  if (!non_negative(range_min)) return fail("range_min must be >= 0 m, got " + num(range_min));
  if (!std::isfinite(range_max) || !(range_max > range_min)) {
    return fail("range_max must be finite and > range_min, got " + num(range_max));
  }
  if (!non_negative(range_noise)) {
    return fail("range_noise must be >= 0 m, got " + num(range_noise));
  }
  if (!positive(pose_rate)) return fail("pose_rate must be > 0 Hz, got " + num(pose_rate));
  if (!(std::abs(truth.time_offset) <= kMaxTimeOffset)) {
    return fail("the time offset must be within +-" + num(kMaxTimeOffset) + " s, got " +
                num(truth.time_offset));
  }
  if (duration * lidar_rate < 1) {  // scans at k / lidar_rate, k = 0 .. duration x lidar_rate
    return fail("duration x lidar_rate must be at least 1, for 2 or more scans");
  }
  const double returns = duration * lidar_rate * (field_of_view / beam_step + 1);
  if (returns > kMaxReturns) {
    return fail("duration x lidar_rate x beams per scan is " + num(returns) +
                " returns, more than the " + num(kMaxReturns) + " a log may hold");
  }
  if (duration * pose_rate > kMaxPoses) {
    return fail("duration x pose_rate is " + num(duration * pose_rate) + " poses, more than the " +
                num(kMaxPoses) + " a log may hold");
  }
  if (!non_negative(pose_noise_pos)) {
    return fail("pose_noise_pos must be >= 0 m, got " + num(pose_noise_pos));
  }
  if (!non_negative(pose_noise_rot)) {
    return fail("pose_noise_rot must be >= 0 rad, got " + num(pose_noise_rot));
  }
  if (!non_negative(pose_noise_highpass)) {
    return fail("pose_noise_highpass must be >= 0 s, got " + num(pose_noise_highpass));
  }
  if (!non_negative(motion_translation)) {
    return fail("motion_translation must be >= 0 m, got " + num(motion_translation));
  }
  // Roll and pitch beyond 45 degrees leave the scan plane mostly on the floor or the sky.
  if (!non_negative(motion_rotation) || motion_rotation > kPi / 4) {
    return fail("motion_rotation must be in [0, pi/4] rad, got " + num(motion_rotation));
  }
  const std::array<double, kNumParams> t = truth.to_array();
  for (int i = 0; i < kNumParams; ++i) {
    if (!std::isfinite(t[i])) return fail(std::string("truth.") + param_name(i) + " is not finite");
  }
  if (!(truth.scale > 0)) return fail("truth.scale must be > 0, got " + num(truth.scale));
  const double reach = motion_translation + truth.t_C_L().norm();
  if (reach > info->max_reach) {
    return fail("motion_translation: " + num(motion_translation) +
                " m plus the lidar's lever arm " + num(truth.t_C_L().norm()) + " m leaves env '" +
                env + "' less than " + num(kClearance) + " m of clearance; at most " +
                num(info->max_reach) + " m in all");
  }
  if (!non_negative(init_translation)) {
    return fail("init_translation must be >= 0 m, got " + num(init_translation));
  }
  if (!non_negative(init_rotation)) {
    return fail("init_rotation must be >= 0 rad, got " + num(init_rotation));
  }
  if (!non_negative(init_scale) || !(init_scale < 1)) {
    return fail("init_scale must be in [0, 1), got " + num(init_scale));
  }
  return true;
}

LidarLog SimLog::lidar_log() const {
  LidarLog log;
  for (const LaserScan& scan : scans) log.add(scan);
  return log;
}

std::vector<std::string> sim_environments() {
  std::vector<std::string> names;
  for (const EnvInfo& e : kEnvs) names.emplace_back(e.name);
  return names;
}

SimLog simulate(const SimOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("invalid simulation options: " + why);
  const World world = find_env(options.env)->make();
  const Motion motion(options, world.centre);
  const Calibration& truth = options.truth;

  SimLog log;
  log.truth = truth;

  // Scans at true times k / lidar_rate, each instantaneous, stamped on the lidar's clock.
  const int num_beams =
      static_cast<int>(std::floor(options.field_of_view / options.beam_step + 1e-9)) + 1;
  const double angle_min = -options.field_of_view / 2;
  ScanCaster caster(world, num_beams, angle_min, options.beam_step, options.range_max);
  Rng range_rng(options.noise_seed_used(), kRangeNoiseStream);
  const Matrix3d R_C_L = truth.R_C_L();
  const Vector3d t_C_L = truth.t_C_L();
  for (long k = 0;; ++k) {
    const double T = static_cast<double>(k) / options.lidar_rate;
    if (T > options.duration) break;
    Matrix3d R_G_C;
    Vector3d t_G_C;
    motion.at(T, &R_G_C, &t_G_C);
    caster.set_pose(R_G_C * R_C_L, t_G_C + R_G_C * t_C_L);
    LaserScan scan;
    scan.stamp = T - truth.time_offset;
    scan.angle_min = angle_min;
    scan.angle_increment = options.beam_step;
    scan.range_min = options.range_min;
    scan.range_max = options.range_max;
    scan.ranges.resize(num_beams);
    for (int i = 0; i < num_beams; ++i) {
      const double range = caster.cast(i);
      scan.ranges[i] =
          range > options.range_max ? kInf : range + options.range_noise * range_rng.normal();
    }
    log.scans.push_back(std::move(scan));
  }

  // Poses at true times j / pose_rate, reaching past both ends so that every scan, whatever the
  // offset, finds its pose.
  const double extra = std::max(0.5, std::abs(truth.time_offset) + 0.2);
  const long j_begin = -static_cast<long>(std::ceil(extra * options.pose_rate));
  const long j_end = static_cast<long>(std::ceil((options.duration + extra) * options.pose_rate));
  Rng pose_rng(options.noise_seed_used(), kPoseNoiseStream);
  const std::size_t n_poses = static_cast<std::size_t>(j_end - j_begin + 1);
  std::vector<Vector3d> noise_t(n_poses), noise_w(n_poses);
  for (std::size_t k = 0; k < n_poses; ++k) {
    for (int a = 0; a < 3; ++a) noise_t[k][a] = options.pose_noise_pos * pose_rng.normal();
    for (int a = 0; a < 3; ++a) noise_w[k][a] = options.pose_noise_rot * pose_rng.normal();
  }
  if (options.pose_noise_highpass > 0) {
    const double width = options.pose_noise_highpass * options.pose_rate;  // samples
    remove_slow_part(width, &noise_t);
    remove_slow_part(width, &noise_w);
  }
  log.poses.reserve(n_poses);
  Eigen::Quaterniond previous(1, 0, 0, 0);
  for (long j = j_begin; j <= j_end; ++j) {
    const double T = static_cast<double>(j) / options.pose_rate;
    Matrix3d R_G_C;
    Vector3d t_G_C;
    motion.at(T, &R_G_C, &t_G_C);
    const Vector3d& dt = noise_t[static_cast<std::size_t>(j - j_begin)];
    const Vector3d& dw = noise_w[static_cast<std::size_t>(j - j_begin)];
    Pose pose;
    pose.stamp = T;
    pose.q_G_C = Eigen::Quaterniond(exp_so3(dw) * R_G_C).normalized();
    if (pose.q_G_C.dot(previous) < 0) pose.q_G_C.coeffs() *= -1;  // keep the sign continuous
    previous = pose.q_G_C;
    pose.t_G_C = (t_G_C + dt) / truth.scale;
    log.poses.push_back(pose);
  }

  // The initial guess: every parameter but the offset moved by its amount, with a random sign.
  Rng init_rng(options.seed, kInitialStream);
  Calibration& init = log.initial;
  init = truth;
  init.x += init_rng.sign() * options.init_translation;
  init.y += init_rng.sign() * options.init_translation;
  init.z += init_rng.sign() * options.init_translation;
  init.roll += init_rng.sign() * options.init_rotation;
  init.pitch += init_rng.sign() * options.init_rotation;
  init.yaw += init_rng.sign() * options.init_rotation;
  init.scale *= 1 + init_rng.sign() * options.init_scale;
  init.time_offset = 0;
  return log;
}

}  // namespace rqecal
