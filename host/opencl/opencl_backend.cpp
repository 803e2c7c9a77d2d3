// The OpenCL engine: per-point data and pair lists live on the device; kernels compute the
// Gaussian pair sum and return one exact partial sum per work-group, added on the host.
#define CL_HPP_TARGET_OPENCL_VERSION 120
#define CL_HPP_MINIMUM_OPENCL_VERSION 120
#define CL_HPP_ENABLE_EXCEPTIONS
#include <CL/opencl.hpp>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <map>
#include <mutex>
#include <thread>

#include "opencl/embedded_kernels.hpp"
#include "parallel.hpp"
#include "rqecal/backend.hpp"
#include "rqecal/error.hpp"

namespace rqecal {
namespace {

constexpr int kItemsPerWorkItem = 16;
// Points per work-item in the grid kernels, one per vector lane: 16 doubles are two AVX-512
// registers (narrower hardware splits the vector). Against 8, each partner's end costs its
// atomics once per 16 points: 1.2x on the per-point mean, the same on the others
// (bench/RESULTS.md).
constexpr int kVectorWidth = 16;
// The kernels' sums are integers in units of 2^-kFixBits of the isotropic peak (FIX_BITS in
// rqe_sum.cl); a point may have fewer than kMaxPartners partners (MAX_PARTNERS), and under the
// per-point mean fewer than kMaxPointMeanPartners (its sums are one 64-bit integer per point).
constexpr int kFixBits = 40;
constexpr std::uint64_t kMaxPartners = 1u << 19;
// The largest relative rounding error of an exact sum (its bound, far above the typical error:
// 4e-9 on the example where the bound is 4e-6) that an evaluation accepts.
constexpr double kMaxRoundingError = 1e-4;
constexpr std::uint64_t kMaxPointMeanPartners = 1u << 24;

const char* cl_error_name(cl_int code) {
  switch (code) {
    case CL_DEVICE_NOT_FOUND:
      return "CL_DEVICE_NOT_FOUND";
    case CL_DEVICE_NOT_AVAILABLE:
      return "CL_DEVICE_NOT_AVAILABLE";
    case CL_MEM_OBJECT_ALLOCATION_FAILURE:
      return "CL_MEM_OBJECT_ALLOCATION_FAILURE";
    case CL_OUT_OF_RESOURCES:
      return "CL_OUT_OF_RESOURCES";
    case CL_OUT_OF_HOST_MEMORY:
      return "CL_OUT_OF_HOST_MEMORY";
    case CL_BUILD_PROGRAM_FAILURE:
      return "CL_BUILD_PROGRAM_FAILURE";
    case CL_INVALID_VALUE:
      return "CL_INVALID_VALUE";
    case CL_INVALID_BUFFER_SIZE:
      return "CL_INVALID_BUFFER_SIZE";
    case CL_INVALID_WORK_GROUP_SIZE:
      return "CL_INVALID_WORK_GROUP_SIZE";
    case CL_INVALID_KERNEL_ARGS:
      return "CL_INVALID_KERNEL_ARGS";
    case CL_PLATFORM_NOT_FOUND_KHR:
      return "CL_PLATFORM_NOT_FOUND_KHR (no OpenCL platform; "
             "install pocl-opencl-icd)";
    default:
      return "an OpenCL error";
  }
}

[[noreturn]] void fail(const cl::Error& e) {
  throw Error(std::string("OpenCL: ") + e.what() + " failed: " + cl_error_name(e.err()) + " (" +
              std::to_string(e.err()) + ")");
}

std::vector<cl::Platform> platforms() {
  std::vector<cl::Platform> list;
  try {
    cl::Platform::get(&list);
  } catch (const cl::Error& e) {
    if (e.err() == CL_PLATFORM_NOT_FOUND_KHR) return {};
    fail(e);
  }
  return list;
}

bool has_double(const cl::Device& device) {
  return device.getInfo<CL_DEVICE_DOUBLE_FP_CONFIG>() != 0;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

cl::Device choose_device(std::string selector) {
  if (selector.empty()) {
    if (const char* env = std::getenv("RQECAL_OPENCL_DEVICE")) selector = env;
  }
  const auto all = list_opencl_devices();
  if (all.empty()) throw Error("OpenCL: no device found (is pocl-opencl-icd installed?)");
  int platform = -1, device = -1;
  if (!selector.empty() && std::sscanf(selector.c_str(), "%d:%d", &platform, &device) != 2) {
    platform = device = -1;
  }
  for (const auto& info : all) {
    const bool match = selector.empty() ? info.double_precision
                       : platform >= 0
                           ? info.platform == platform && info.device == device
                           : lower(info.device_name).find(lower(selector)) != std::string::npos;
    if (!match) continue;
    if (!info.double_precision) {
      throw Error("OpenCL: device '" + info.device_name + "' has no double precision");
    }
    std::vector<cl::Device> devices;
    platforms()[info.platform].getDevices(CL_DEVICE_TYPE_ALL, &devices);
    return devices[info.device];
  }
  throw Error(selector.empty()
                  ? "OpenCL: no device with double precision"
                  : "OpenCL: no device matches '" + selector + "' (see `rqecal devices`)");
}

// Context, queue and built program for one device and build configuration, shared by all
// backends in the process so each program is compiled once.
struct Runtime {
  cl::Context context;
  cl::Device device;
  cl::CommandQueue queue;
  cl::Program program;
};

std::shared_ptr<Runtime> runtime_for(const cl::Device& device, int work_group_size,
                                     bool grid_float) {
  // rqe_grid.cl uses the helpers of rqe_sum.cl, so one program holds both.
  const std::string source =
      opencl::embedded_kernels().at("rqe_sum.cl") + opencl::embedded_kernels().at("rqe_grid.cl");
  const std::string defines =
      "#define REAL double\n#define REALV double" + std::to_string(kVectorWidth) + "\n#define VW " +
      std::to_string(kVectorWidth) + "\n#define WG " + std::to_string(work_group_size) +
      "\n#define ITEMS " + std::to_string(kItemsPerWorkItem) + "\n#define GRID_FLOAT " +
      (grid_float ? "1" : "0") + "\n";
  const std::string key = std::to_string(reinterpret_cast<std::uintptr_t>(device())) + "|" +
                          defines + "|" + std::to_string(std::hash<std::string>{}(source));
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<Runtime>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  if (auto it = cache.find(key); it != cache.end()) return it->second;

  auto rt = std::make_shared<Runtime>();
  rt->device = device;
  rt->context = cl::Context(device);
  rt->queue = cl::CommandQueue(rt->context, device);
  rt->program = cl::Program(rt->context, defines + source);
  try {
    rt->program.build({device}, "-cl-std=CL1.2");
  } catch (const cl::Error& e) {
    const std::string log = rt->program.getBuildInfo<CL_PROGRAM_BUILD_LOG>(device);
    throw Error(std::string("OpenCL: building the kernels failed (") + cl_error_name(e.err()) +
                "):\n" + log);
  }
  cache[key] = rt;
  return rt;
}

// Points sorted by the cell of a uniform grid with cell edge h = (radius + skin) / reach, as
// rqe_grid.cl reads them: coordinates and covariances as blocks of `stride` (structure of
// arrays, padded by one vector). Cell (cx, cy, cz) spans [lo + (c - reach) h,
// lo + (c - reach + 1) h) per axis.
struct CellGrid {
  static constexpr int kKeyBits = 21;  // per axis, as KEY_BITS in rqe_grid.cl
  static constexpr std::size_t kLargeSort = 100000;  // from here two threads sort, by radix
  struct Entry {
    std::uint64_t key;
    double x;
    std::uint32_t point;
    bool operator<(const Entry& o) const {
      return key != o.key ? key < o.key : x != o.x ? x < o.x : point < o.point;
    }
  };
  std::vector<Entry> order;         // by cell, then x, then point: each row of cells ascends in x
  // sort_entries' buffers, kept between builds.
  std::vector<Entry> radix_scratch;
  std::vector<std::uint64_t> packed, packed_scratch;
  std::size_t stride = 0;           // points + kVectorWidth
  // In cell order: p, cov and x0 in double, or with `single` p_single, cov_single and x0_single
  // in float, the coordinates relative to lo (the kernels' GRID_FLOAT).
  bool single = false;
  std::vector<double> p, cov;
  std::vector<float> p_single, cov_single, x0_single;
  std::vector<cl_uint> scan;        // in cell order, padded
  std::vector<cl_ulong> cell_keys;  // sorted, unique
  std::vector<cl_uint> cell_start;  // cell c: points [start[c], start[c+1])
  std::vector<cl_uint> point_cell;
  // Cell c, row k = side (dz + reach) + (dy + reach), side = 2 reach + 1: points [x, y).
  std::vector<cl_uint2> rows;
  std::uint64_t most_candidates = 0;  // the most points in one cell's rows: a bound on partners
  std::vector<double> x0;  // with a skin: the build positions' x in cell order (p's x block else)
  // Runs of up to kVectorWidth points (first, count) in one line of cells (fixed y, z), their
  // cells at most one apart in x: one work-item each in the group kernels (rqe_grid.cl).
  std::vector<cl_uint2> groups;
  Eigen::Vector3d lo;
  double extent = 0;  // m: the cloud's longest side, and the cells around it
  double h = 0;
  int reach = 1;          // cells of edge (radius + skin) / reach; partners lie within reach cells
  int next_reach = 1;     // what the next build should use, from this one's crowding
  bool isotropic = true;  // every covariance is zero: the kernel needs no cov buffer
  std::uint64_t cov_tag = 0;  // the WorldCloud::cov_tag cov was gathered from (0: none held)
  double built_radius = 0, built_skin = 0;  // what the last build was for
  SkinAnchor built_at;                      // and where the points were then

  // In float, a bound on how far a coordinate's rounding, a cell bound's and a distance's move a
  // point against the cells: a few float roundings of the grid's extent and the radius.
  double float_slack(double radius) const { return std::ldexp(extent + radius, -20); }

  // The grid of the last build still finds every pair within `radius`.
  bool reusable(const WorldCloud& cloud, double radius, double skin) const {
    return radius == built_radius && built_at.holds(cloud, skin);
  }

  // Cells of edge (radius + skin) / cell_reach (skin >= 0).
  void build(const WorldCloud& cloud, double radius, double skin, int cell_reach) {
    const std::size_t n_points = cloud.size();
    const bool parallel = n_points >= kParallelPoints;
    const Eigen::Vector3d& front = cloud.p_G.front();
    Eigen::Vector3d half_lo[2] = {front, front}, half_hi[2] = {front, front};
    in_indexed_halves(n_points, parallel, [&](int half, std::size_t begin, std::size_t end) {
      // Locals: the halves' results share a cache line.
      Eigen::Vector3d low = front, high = front;
      for (std::size_t i = begin; i < end; ++i) {
        low = low.cwiseMin(cloud.p_G[i]);
        high = high.cwiseMax(cloud.p_G[i]);
      }
      half_lo[half] = low;
      half_hi[half] = high;
    });
    lo = half_lo[0].cwiseMin(half_lo[1]);
    const Eigen::Vector3d hi = half_hi[0].cwiseMax(half_hi[1]);
    extent = (hi - lo).maxCoeff() + 2 * (radius + skin);
    if (single && extent > kGridFloatMaxExtent) {
      char message[320];
      std::snprintf(message, sizeof message,
                    "OpenCL grid: the cloud spans %.0f m, more than --precision float takes "
                    "(%.0f m: it rounds a coordinate to the cloud's extent x 2^-24, 60 um at 1 km, "
                    "where that starts to rival a 0.1 mm step of the search); use --precision "
                    "double",
                    extent, kGridFloatMaxExtent);
      throw Error(message);
    }
    const double limit = static_cast<double>((1ULL << kKeyBits) - 2);
    reach = cell_reach;
    h = (radius + skin) / reach;
    if (reach > 1 && !(((hi - lo) / h).maxCoeff() + reach < limit)) {  // a very long cloud
      reach = 1;
      h = radius + skin;
    }
    built_radius = radius;
    built_skin = skin;
    built_at.set(cloud, skin);
    order.resize(n_points);
    bool outside[2] = {false, false};
    in_indexed_halves(n_points, parallel, [&](int half, std::size_t begin, std::size_t end) {
      for (std::size_t i = begin; i < end; ++i) {
        // + reach keeps the rows below a cell non-negative (rqe_grid.cl: cell c spans from
        // lo + (c - reach) h).
        const Eigen::Vector3d c = ((cloud.p_G[i] - lo).array() / h).floor() + reach;
        if (!(c.maxCoeff() < limit)) {
          outside[half] = true;
          return;
        }
        const auto key = (static_cast<std::uint64_t>(c.z()) << (2 * kKeyBits)) |
                         (static_cast<std::uint64_t>(c.y()) << kKeyBits) |
                         static_cast<std::uint64_t>(c.x());
        order[i] = {key, cloud.p_G[i].x(), static_cast<std::uint32_t>(i)};
      }
    });
    if (outside[0] || outside[1]) {
      char message[320];
      std::snprintf(message, sizeof message,
                    "OpenCL grid: the cloud spans %.6g m, more than 2^21 cells of %.6g m (the "
                    "radius) along an axis; use a larger radius or the FLANN pair list "
                    "(--neighbours flann)",
                    (hi - lo).maxCoeff(), h);
      throw Error(message);
    }
    const Eigen::Vector3d cells = ((hi - lo).array() / h).floor() + 1;
    sort_entries(&order, static_cast<std::uint64_t>(cells.x()),
                 static_cast<std::uint64_t>(cells.y()), static_cast<std::uint64_t>(cells.z()));
    stride = cloud.size() + kVectorWidth;
    scan.assign(stride, 0);
    point_cell.resize(cloud.size());
    cov_tag = 0;  // a new order
    refresh(cloud);
    x0.clear();
    x0_single.clear();
    if (skin > 0 && single) {
      x0_single.assign(p_single.begin(), p_single.begin() + static_cast<std::ptrdiff_t>(stride));
    } else if (skin > 0) {
      x0.assign(p.begin(), p.begin() + static_cast<std::ptrdiff_t>(stride));
    }
    // Each half counts the cells that begin in it, then numbers them after the first half's.
    const auto starts_cell = [&](std::size_t n) {
      return n == 0 || order[n].key != order[n - 1].key;
    };
    std::size_t cells_begun[2] = {0, 0};
    in_indexed_halves(n_points, parallel, [&](int half, std::size_t begin, std::size_t end) {
      std::size_t begun = 0;
      for (std::size_t n = begin; n < end; ++n) {
        scan[n] = cloud.scan[order[n].point];
        begun += starts_cell(n);
      }
      cells_begun[half] = begun;
    });
    cell_keys.resize(cells_begun[0] + cells_begun[1]);
    cell_start.resize(cell_keys.size() + 1);
    in_indexed_halves(n_points, parallel, [&](int half, std::size_t begin, std::size_t end) {
      std::size_t cell = half == 0 ? 0 : cells_begun[0];  // the next cell's index
      for (std::size_t n = begin; n < end; ++n) {
        if (starts_cell(n)) {
          cell_keys[cell] = order[n].key;
          cell_start[cell] = static_cast<cl_uint>(n);
          ++cell;
        }
        point_cell[n] = static_cast<cl_uint>(cell - 1);
      }
    });
    cell_start.back() = static_cast<cl_uint>(order.size());
    choose_next_reach();
    build_rows();
    build_groups();
  }

  // The points' current coordinates and covariances in the cell order of the last build; the
  // covariances only when their tag says they may have changed. Returns whether they were.
  bool refresh(const WorldCloud& cloud) {
    const bool gather_cov = cloud.cov_tag == 0 || cloud.cov_tag != cov_tag;
    if (gather_cov) {
      isotropic = cloud.zero_covariance ||
                  std::all_of(cloud.cov.begin(), cloud.cov.end(),
                              [](const SymMat3& c) { return c == SymMat3{0, 0, 0, 0, 0, 0}; });
      cov_tag = cloud.cov_tag;
    }
    // Only the points are written below; the padding after each block stays zero.
    if (single) {
      gather(cloud, gather_cov, lo, &p_single, &cov_single);
    } else {
      gather(cloud, gather_cov, Eigen::Vector3d::Zero(), &p, &cov);
    }
    return gather_cov;
  }

  // Coordinates less `origin` into *points, and with gather_cov the covariances into *covs,
  // each as blocks of stride.
  template <typename Real>
  void gather(const WorldCloud& cloud, bool gather_cov, const Eigen::Vector3d& origin,
              std::vector<Real>* points, std::vector<Real>* covs) {
    const auto resize_zeroed = [](std::vector<Real>* v, std::size_t size) {
      if (v->size() != size) v->assign(size, Real{0});
    };
    resize_zeroed(points, 3 * stride);
    resize_zeroed(covs, isotropic ? 0 : 6 * stride);
    Real* const pts = points->data();
    Real* const cv = covs->data();
    in_two_halves(order.size(), order.size() >= kParallelPoints,
                  [&](std::size_t begin, std::size_t end) {
                    for (std::size_t n = begin; n < end; ++n) {
                      const std::uint32_t i = order[n].point;
                      for (int a = 0; a < 3; ++a) {
                        pts[a * stride + n] = static_cast<Real>(cloud.p_G[i][a] - origin[a]);
                      }
                      if (gather_cov && !isotropic) {
                        for (int a = 0; a < 6; ++a) {
                          cv[a * stride + n] = static_cast<Real>(cloud.cov[i][a]);
                        }
                      }
                    }
                  });
  }

  // On crowded clouds cells of r / 2 (25 rows of 5 cells) test fewer candidates than cells of r
  // (9 rows of 3) at more row set-ups and a larger host build: 15-35 % faster per evaluation
  // where a point's cell of r holds 100 or more points on average, slower on sparse clouds
  // (bench/RESULTS.md). Halving a cell takes 4-7x fewer points per cell on these surfaces, so a
  // grid of r / 2 goes back to r below 15. The reach never changes the sum's bits.
  void choose_next_reach() {
    double crowd = 0;  // the mean over points of their cell's population
    for (std::size_t c = 0; c + 1 < cell_start.size(); ++c) {
      const double k = cell_start[c + 1] - cell_start[c];
      crowd += k * k;
    }
    crowd /= static_cast<double>(order.size());
    next_reach = reach == 1 ? (crowd >= 100 ? 2 : 1) : (crowd < 15 ? 1 : reach);
  }

  // Sorts the entries by key, then x, then point, for cells of nx by ny by nz: a stable radix
  // sort of (the cell's index in the grid's box, point) packed in 64 bits, 11 bits a pass (2
  // passes on the simulated room), each pass on two threads, then each cell's few points by x,
  // two threads taking a half of the cells (std::sort of the entries took 58 ms of a 1 M-point
  // build, bench/RESULTS.md).
  // The order is total: the same on every run and thread count.
  void sort_entries(std::vector<Entry>* entries, std::uint64_t nx, std::uint64_t ny,
                    std::uint64_t nz) {
    auto& v = *entries;
    int bits = 0;
    while (bits < 64 && (nx * ny * nz - 1) >> bits != 0) ++bits;
    if (v.size() < kLargeSort || bits > 32) {
      sort_in_two_halves(entries);
      return;
    }
    const std::uint64_t base = static_cast<std::uint64_t>(reach), mask = (1ULL << kKeyBits) - 1;
    packed.resize(v.size());
    packed_scratch.resize(v.size());
    std::uint64_t most[2] = {0, 0};
    in_indexed_halves(v.size(), true, [&](int half, std::size_t begin, std::size_t end) {
      std::uint64_t most_here = 0;
      for (std::size_t i = begin; i < end; ++i) {  // v is in point order here
        const std::uint64_t key = v[i].key;
        const std::uint64_t index =
            (((key >> (2 * kKeyBits)) - base) * ny + (((key >> kKeyBits) & mask) - base)) * nx +
            ((key & mask) - base);
        most_here = std::max(most_here, index);
        packed[i] = index << 32 | v[i].point;
      }
      most[half] = most_here;
    });
    if (std::max(most[0], most[1]) >> bits != 0) {  // outside the box: never sort wrongly
      sort_in_two_halves(entries);
      return;
    }
    // Each half counts its digits, then writes its entries after the same digit's entries of the
    // half before it: stable, the order one thread would give.
    constexpr int kDigitBits = 11;
    constexpr std::size_t kBuckets = std::size_t{1} << kDigitBits;
    std::vector<std::size_t> next[2] = {std::vector<std::size_t>(kBuckets),
                                        std::vector<std::size_t>(kBuckets)};
    for (int shift = 32; shift < 32 + bits; shift += kDigitBits) {
      in_indexed_halves(packed.size(), true, [&](int half, std::size_t begin, std::size_t end) {
        std::vector<std::size_t>& count = next[half];
        std::fill(count.begin(), count.end(), 0);
        for (std::size_t i = begin; i < end; ++i) ++count[(packed[i] >> shift) & (kBuckets - 1)];
      });
      std::size_t at = 0;
      for (std::size_t d = 0; d < kBuckets; ++d) {
        const std::size_t first = next[0][d], second = next[1][d];
        next[0][d] = at;
        next[1][d] = at + first;
        at += first + second;
      }
      in_indexed_halves(packed.size(), true, [&](int half, std::size_t begin, std::size_t end) {
        std::vector<std::size_t>& to = next[half];
        for (std::size_t i = begin; i < end; ++i) {
          const std::uint64_t x = packed[i];
          packed_scratch[to[(x >> shift) & (kBuckets - 1)]++] = x;
        }
      });
      packed.swap(packed_scratch);
    }
    radix_scratch.swap(v);  // the entries in point order
    v.resize(radix_scratch.size());
    std::size_t middle = v.size() / 2;  // on a cell boundary
    while (middle > 0 && middle < v.size() && packed[middle] >> 32 == packed[middle - 1] >> 32) {
      ++middle;
    }
    in_indexed_halves(v.size(), true, [&](int half, std::size_t, std::size_t) {
      const std::size_t begin = half == 0 ? 0 : middle, end = half == 0 ? middle : v.size();
      for (std::size_t n = begin; n < end; ++n) v[n] = radix_scratch[packed[n] & 0xffffffffu];
      for (std::size_t a = begin; a < end;) {
        std::size_t b = a + 1;
        while (b < end && v[b].key == v[a].key) ++b;
        if (b - a > 1) {
          std::sort(v.begin() + static_cast<std::ptrdiff_t>(a),
                    v.begin() + static_cast<std::ptrdiff_t>(b));
        }
        a = b;
      }
    });
  }

  // The fallback for very large boxes: two threads sort a half each, then merge.
  static void sort_in_two_halves(std::vector<Entry>* entries) {
    auto& v = *entries;
    if (v.size() < kLargeSort) {
      std::sort(v.begin(), v.end());
      return;
    }
    const auto middle = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::thread first([&] { std::sort(v.begin(), middle); });
    std::sort(middle, v.end());
    first.join();
    std::inplace_merge(v.begin(), middle, v.end());
  }

  void build_groups() {
    groups.clear();
    const std::uint64_t line_mask = ~((1ULL << kKeyBits) - 1);  // the key without x
    std::uint64_t group_key = 0;
    for (std::size_t n = 0; n < order.size(); ++n) {
      const std::uint64_t key = cell_keys[point_cell[n]];
      if (groups.empty() || groups.back().s[1] == kVectorWidth ||
          (key & line_mask) != (group_key & line_mask) || key > group_key + 1) {
        groups.push_back({{static_cast<cl_uint>(n), 0}});
        group_key = key;
      }
      ++groups.back().s[1];
    }
  }

  // Row (dy, dz) of cell (cx, cy, cz) holds the cells (cx - reach .. cx + reach, cy + dy,
  // cz + dz): key range [key + offset - reach, key + offset + reach] for a fixed offset, which
  // rises with the key, so one sweep per row offset finds them for every cell.
  void build_rows() {
    const std::size_t n_cells = cell_keys.size();
    const int side = 2 * reach + 1, n_rows = side * side;
    rows.resize(n_rows * n_cells);
    std::vector<std::int64_t> offsets(n_rows);
    for (int k = 0; k < n_rows; ++k) {
      offsets[k] = (static_cast<std::int64_t>(k / side - reach) << (2 * kKeyBits)) +
                   (static_cast<std::int64_t>(k % side - reach) << kKeyBits);
    }
    std::uint64_t most[2] = {0, 0};
    // Two threads sweep a half of the cells each, from where a sweep from the first cell would be.
    in_indexed_halves(
        n_cells, order.size() >= kParallelPoints,
        [&](int half, std::size_t begin, std::size_t end) {
          std::vector<std::size_t> first(n_rows), last(n_rows);
          for (int k = 0; k < n_rows && begin < end; ++k) {
            const std::uint64_t low = cell_keys[begin] + offsets[k] - reach;
            first[k] = static_cast<std::size_t>(
                std::lower_bound(cell_keys.begin(), cell_keys.end(), low) - cell_keys.begin());
            last[k] = first[k];
          }
          std::uint64_t most_here = 0;
          for (std::size_t c = begin; c < end; ++c) {
            std::uint64_t candidates = 0;
            for (int k = 0; k < n_rows; ++k) {
              const std::uint64_t low = cell_keys[c] + offsets[k] - reach,
                                  high = cell_keys[c] + offsets[k] + reach;
              std::size_t& f = first[k];
              std::size_t& l = last[k];
              while (f < n_cells && cell_keys[f] < low) ++f;
              l = std::max(l, f);
              while (l < n_cells && cell_keys[l] <= high) ++l;
              rows[n_rows * c + k] = {{cell_start[f], cell_start[l]}};
              candidates += cell_start[l] - cell_start[f];
            }
            most_here = std::max(most_here, candidates);
          }
          most[half] = most_here;
        });
    most_candidates = std::max(most[0], most[1]);
  }
};

// A real argument of the grid kernels, which take it as GREAL: float or double.
struct GridReal {
  double value;
  bool single;
};

template <typename T>
void set_arg(cl::Kernel& kernel, cl_uint index, const T& arg) {
  kernel.setArg(index, arg);
}
void set_arg(cl::Kernel& kernel, cl_uint index, const GridReal& arg) {
  if (arg.single) {
    kernel.setArg(index, static_cast<cl_float>(arg.value));
  } else {
    kernel.setArg(index, static_cast<cl_double>(arg.value));
  }
}

template <typename... Args>
void set_args(cl::Kernel& kernel, const Args&... args) {
  cl_uint index = 0;
  (set_arg(kernel, index++, args), ...);
}

class OpenClBackend final : public CostBackend {
 public:
  explicit OpenClBackend(const OpenClOptions& options)
      : wg_(options.work_group_size), cell_reach_(options.grid_cell_reach) {
    grid_.single = options.grid_float;
    if (cell_reach_ < 0 || cell_reach_ > 2) {
      throw Error("OpenCL: the grid's cell reach must be 0 (automatic), 1 or 2, got " +
                  std::to_string(cell_reach_));
    }
    if (wg_ <= 0 || (wg_ & (wg_ - 1)) != 0) {
      throw Error("OpenCL: work-group size must be a power of two, got " + std::to_string(wg_));
    }
    try {
      rt_ = runtime_for(choose_device(options.device), wg_, options.grid_float);
      pair_kernel_ = cl::Kernel(rt_->program, "pair_sum");
      self_kernel_ = cl::Kernel(rt_->program, "self_sum");
      grid_kernel_ = cl::Kernel(rt_->program, "grid_sum");
      point_means_kernel_ = cl::Kernel(rt_->program, "point_means");
      // The per-point mean adds each pair to both its ends with 64-bit atomics.
      if (rt_->device.getInfo<CL_DEVICE_EXTENSIONS>().find("cl_khr_int64_base_atomics") !=
          std::string::npos) {
        pair_point_kernel_ = cl::Kernel(rt_->program, "pair_point_sums");
        grid_point_sums_kernel_ = cl::Kernel(rt_->program, "grid_point_sums");
      }
      device_name_ = rt_->device.getInfo<CL_DEVICE_NAME>();
    } catch (const cl::Error& e) {
      fail(e);
    }
  }

  std::string name() const override { return "opencl"; }
  bool has_device_grid() const override { return true; }

  KernelSums grid_sum(const WorldCloud& cloud, const KernelParams& params) override {
    if (cloud.size() >= std::numeric_limits<cl_int>::max()) {
      throw Error("OpenCL: too many points for one evaluation");
    }
    cloud.check_consistent();
    if (params.per_point) require_atomics();
    KernelSums sums;
    if (cloud.size() == 0) return sums;
    try {
      const bool reuse = grid_.reusable(cloud, params.radius, params.skin);
      bool new_cov = true;
      if (reuse) {
        new_cov = grid_.refresh(cloud);
      } else {
        grid_.build(cloud, params.radius, std::max(params.skin, 0.0),
                    cell_reach_ > 0 ? cell_reach_ : grid_.next_reach);
        sums.searched = true;
      }
      const auto n_points = static_cast<cl_uint>(cloud.size());
      write_reals(&points_, &points_capacity_, grid_.p, grid_.p_single);
      if (grid_.isotropic) {  // the kernel never reads it; it only needs a buffer to bind
        reserve(&covariances_, &covariances_capacity_, 64, CL_MEM_READ_ONLY);
        device_cov_tag_ = 0;
      } else if (new_cov || grid_.cov_tag == 0 || device_cov_tag_ != grid_.cov_tag) {
        write_reals(&covariances_, &covariances_capacity_, grid_.cov, grid_.cov_single);
        device_cov_tag_ = grid_.cov_tag;
      }
      if (!reuse || !grid_on_device_) {  // the structure stays on the device while reused
        write(&scans_, &scans_capacity_, grid_.scan.data(), grid_.scan.size() * sizeof(cl_uint));
        write(&cell_keys_, &cell_keys_capacity_, grid_.cell_keys.data(),
              grid_.cell_keys.size() * sizeof(cl_ulong));
        write(&point_cell_, &point_cell_capacity_, grid_.point_cell.data(),
              grid_.point_cell.size() * sizeof(cl_uint));
        write(&rows_, &rows_capacity_, grid_.rows.data(), grid_.rows.size() * sizeof(cl_uint2));
        write(&groups_, &groups_capacity_, grid_.groups.data(),
              grid_.groups.size() * sizeof(cl_uint2));
        const bool skin = !grid_.x0.empty() || !grid_.x0_single.empty();
        if (skin) write_reals(&x0_, &x0_capacity_, grid_.x0, grid_.x0_single);
        x0_is_points_ = !skin;
        grid_on_device_ = true;
      }
      const cl::Buffer& x0 = x0_is_points_ ? points_ : x0_;  // no skin: x0 is p's x block
      cl::Kernel& k = params.per_point ? grid_point_sums_kernel_ : grid_kernel_;
      const auto n_groups = static_cast<cl_uint>(grid_.groups.size());
      const std::size_t groups = (n_groups + wg_ - 1) / wg_;
      ensure_partials(groups);
      reserve(&partial_self_, &partial_self_capacity_, 4 * groups * sizeof(cl_ulong),
              CL_MEM_WRITE_ONLY);
      reserve(&partial_self_counts_, &partial_self_counts_capacity_, 2 * groups * sizeof(cl_uint),
              CL_MEM_WRITE_ONLY);
      // In float the coordinates are relative to lo, and every bound widens by a few of their
      // roundings (float_slack), so the float distances within r are all found.
      const bool single = grid_.single;
      const auto real = [single](double v) { return GridReal{v, single}; };
      const double lo_y = single ? 0 : grid_.lo.y(), lo_z = single ? 0 : grid_.lo.z();
      const double move = 0.5 * grid_.built_skin + (single ? grid_.float_slack(params.radius) : 0);
      const auto bind = [&](const auto&... outputs) {
        set_args(k, points_, covariances_, scans_, cell_keys_, rows_, point_cell_, x0, n_points,
                 static_cast<cl_uint>(grid_.stride), real(lo_y), real(lo_z), real(grid_.h),
                 real(move), static_cast<cl_int>(grid_.reach), real(params.radius * params.radius),
                 real(2 * params.sigma * params.sigma), static_cast<cl_uint>(params.min_scan_gap),
                 kernel_form(params), static_cast<cl_int>(params.taper), groups_, n_groups,
                 outputs...);
      };
      if (params.per_point) {
        check_point_mean_partners(grid_.most_candidates, "within reach of one grid cell");
        zero_point_sums(cloud.size());
        bind(point_sums_, point_counts_);
        run(k, groups);
        return point_means(cloud.size(), params, sums.searched);
      }
      bind(partial_fixed_, partial_counts_, partial_self_, partial_self_counts_);
      run(k, groups);
      const bool searched = sums.searched;
      const double peak = isotropic_peak(params.sigma);
      sums = pair_sums(read_partials(partial_fixed_, partial_counts_, groups), peak);
      sums.searched = searched;
      if (params.min_scan_gap == 0) {
        sums.self_sum = peak * read_partials(partial_self_, partial_self_counts_, groups).sum;
      }
      check_resolution(sums, params, cloud.size(), peak);
    } catch (const cl::Error& e) {
      fail(e);
    }
    return sums;
  }
  std::string device() const override { return device_name_; }

  KernelSums sum(const WorldCloud& cloud, const PairList& candidates,
                 const KernelParams& params) override {
    if (candidates.size() > std::numeric_limits<cl_uint>::max() ||
        cloud.size() > std::numeric_limits<cl_uint>::max()) {
      throw Error("OpenCL: too many points or pairs for one evaluation");
    }
    cloud.check_consistent();
    if (params.per_point) require_atomics();
    KernelSums sums;
    if (cloud.size() == 0) return sums;
    try {
      const double s2 = 2 * params.sigma * params.sigma, peak = isotropic_peak(params.sigma);
      upload(cloud, candidates);
      const auto n_pairs = static_cast<cl_uint>(candidates.size());
      const auto n_points = static_cast<cl_uint>(cloud.size());
      if (params.per_point) return point_mean_sum(cloud, candidates, params);
      if (n_pairs > 0) {
        const std::size_t groups = group_count(n_pairs);
        ensure_partials(groups);
        set_args(pair_kernel_, points_, covariances_, scans_, first_, second_, n_pairs,
                 params.radius * params.radius, s2, static_cast<cl_uint>(params.min_scan_gap),
                 static_cast<cl_int>(params.taper), static_cast<cl_int>(params.metric),
                 partial_fixed_, partial_counts_);
        run(pair_kernel_, groups);
        sums = pair_sums(read_partials(partial_fixed_, partial_counts_, groups), peak);
      }
      if (params.min_scan_gap == 0 && params.metric) {  // every self term is the peak
        sums.self_sum = peak * static_cast<double>(n_points);
      } else if (params.min_scan_gap == 0) {
        const std::size_t groups = group_count(n_points);
        ensure_partials(groups);
        set_args(self_kernel_, covariances_, n_points, s2, partial_fixed_, partial_counts_);
        run(self_kernel_, groups);
        sums.self_sum = peak * read_partials(partial_fixed_, partial_counts_, groups).sum;
      }
      check_resolution(sums, params, cloud.size(), peak);
    } catch (const cl::Error& e) {
      fail(e);
    }
    return sums;
  }

 private:
  struct GroupSums {
    double sum = 0, weight = 0;  // in the kernels' unit
    std::uint64_t count = 0, flagged = 0;
  };

  // The per-point mean adds to both ends of a pair with 64-bit atomics.
  void require_atomics() const {
    if (pair_point_kernel_() != nullptr) return;
    throw Error("OpenCL: the per-point mean needs 64-bit atomics (cl_khr_int64_base_atomics), "
                "which " + device_name_ + " lacks; use --backend cpu or another --cost");
  }

  std::size_t group_count(std::size_t items) const {
    const std::size_t per_group = static_cast<std::size_t>(wg_) * kItemsPerWorkItem;
    return (items + per_group - 1) / per_group;
  }

  // Grows `buffer` to hold `bytes`; returns true when it was (re)allocated.
  bool reserve(cl::Buffer* buffer, std::size_t* capacity, std::size_t bytes, cl_mem_flags flags) {
    if (bytes <= *capacity && (*buffer)() != nullptr) return false;
    *capacity = std::max<std::size_t>(bytes, 64);
    *buffer = cl::Buffer(rt_->context, flags, *capacity);
    return true;
  }

  // The grid's doubles, or in float its floats.
  void write_reals(cl::Buffer* buffer, std::size_t* capacity, const std::vector<double>& doubles,
                   const std::vector<float>& floats) {
    if (grid_.single) {
      write(buffer, capacity, floats.data(), floats.size() * sizeof(float));
    } else {
      write(buffer, capacity, doubles.data(), doubles.size() * sizeof(double));
    }
  }

  // Grows a read-only buffer as needed and queues the copy of `bytes` from `data` into it.
  void write(cl::Buffer* buffer, std::size_t* capacity, const void* data, std::size_t bytes) {
    reserve(buffer, capacity, bytes, CL_MEM_READ_ONLY);
    rt_->queue.enqueueWriteBuffer(*buffer, CL_FALSE, 0, bytes, data);
  }

  void upload(const WorldCloud& cloud, const PairList& candidates) {
    const std::size_t point_bytes = cloud.size() * 3 * sizeof(double);
    const std::size_t cov_bytes = cloud.size() * 6 * sizeof(double);
    write(&points_, &points_capacity_, cloud.p_G.front().data(), point_bytes);
    write(&covariances_, &covariances_capacity_, cloud.cov.front().data(), cov_bytes);
    device_cov_tag_ = 0;      // in point order, not the grid's
    grid_on_device_ = false;  // scans_ too
    write(&scans_, &scans_capacity_, cloud.scan.data(), cloud.size() * sizeof(cl_uint));
    // Pair lists change only when the neighbour search runs again.
    const std::size_t pair_bytes = candidates.size() * sizeof(cl_uint);
    bool grown = reserve(&first_, &first_capacity_, pair_bytes, CL_MEM_READ_ONLY);
    grown = reserve(&second_, &second_capacity_, pair_bytes, CL_MEM_READ_ONLY) || grown;
    if (candidates.size() > 0 &&
        (grown || &candidates != uploaded_list_ || candidates.version != uploaded_version_)) {
      rt_->queue.enqueueWriteBuffer(first_, CL_FALSE, 0, pair_bytes, candidates.first.data());
      rt_->queue.enqueueWriteBuffer(second_, CL_FALSE, 0, pair_bytes, candidates.second.data());
      uploaded_list_ = &candidates;
      uploaded_version_ = candidates.version;
    }
  }

  // The per-point mean over the uploaded pair list: both ends' sums by atomics, then the means.
  KernelSums point_mean_sum(const WorldCloud& cloud, const PairList& candidates,
                            const KernelParams& params) {
    check_point_mean_partners(most_listed_partners(cloud.size(), candidates),
                              "in the pair list for one point");
    const auto n_pairs = static_cast<cl_uint>(candidates.size());
    zero_point_sums(cloud.size());
    if (n_pairs > 0) {
      set_args(pair_point_kernel_, points_, covariances_, scans_, first_, second_, n_pairs,
               params.radius * params.radius, 2 * params.sigma * params.sigma,
               static_cast<cl_uint>(params.min_scan_gap), static_cast<cl_int>(params.taper),
               static_cast<cl_int>(params.metric), point_sums_, point_counts_);
      run(pair_point_kernel_, group_count(n_pairs));
    }
    return point_means(cloud.size(), params, false);
  }

  // Zeroed per-point sums for the atomics of a per-point mean's first pass.
  void zero_point_sums(std::size_t n_points) {
    reserve(&point_sums_, &point_sums_capacity_, 2 * n_points * sizeof(cl_ulong),
            CL_MEM_READ_WRITE);
    reserve(&point_counts_, &point_counts_capacity_, n_points * sizeof(cl_uint),
            CL_MEM_READ_WRITE);
    rt_->queue.enqueueFillBuffer(point_sums_, cl_ulong{0}, 0, 2 * n_points * sizeof(cl_ulong));
    rt_->queue.enqueueFillBuffer(point_counts_, cl_uint{0}, 0, n_points * sizeof(cl_uint));
  }

  // The per-point mean's second pass over the first pass's per-point sums.
  KernelSums point_means(std::size_t n_points, const KernelParams& params, bool searched) {
    const std::size_t groups = (n_points + wg_ - 1) / wg_;
    ensure_partials(groups);
    set_args(point_means_kernel_, point_sums_, point_counts_, static_cast<cl_uint>(n_points),
             static_cast<cl_int>(params.taper), params.partner_floor, partial_fixed_,
             partial_counts_);
    run(point_means_kernel_, groups);
    KernelSums sums = point_mean_sums(read_partials(partial_fixed_, partial_counts_, groups), params);
    sums.searched = searched;
    return sums;
  }

  // KernelSums of the per-point mean from its reduced partials (grid or pair list).
  static KernelSums point_mean_sums(const GroupSums& means, const KernelParams& params) {
    check_resolution(means.sum, means.count);
    return pair_sums(means, isotropic_peak(params.sigma));
  }

  // The most partners any point has in a pair list (counted once per list version).
  std::uint64_t most_listed_partners(std::size_t n_points, const PairList& candidates) {
    if (&candidates == counted_list_ && candidates.version == counted_version_) {
      return counted_most_;
    }
    std::vector<std::uint32_t> partners(n_points, 0);
    for (std::size_t n = 0; n < candidates.size(); ++n) {
      ++partners[candidates.first[n]];
      ++partners[candidates.second[n]];
    }
    counted_most_ = partners.empty() ? 0 : *std::max_element(partners.begin(), partners.end());
    counted_list_ = &candidates;
    counted_version_ = candidates.version;
    return counted_most_;
  }

  // The per-point mean's sums hold a point's terms in one 64-bit integer each, exact below
  // kMaxPointMeanPartners partners; `most` bounds every point's partners from above.
  static void check_point_mean_partners(std::uint64_t most, const char* where) {
    if (most < kMaxPointMeanPartners) return;
    throw Error("OpenCL: " + std::to_string(most) + " points lie " + where + ", " +
                std::to_string(kMaxPointMeanPartners) +
                " or more, which the per-point mean's exact sums do not allow; use a smaller "
                "radius or thin the log (--thin)");
  }

  // KernelSums of reduced partials: the sum in the kernels' unit times the peak.
  static KernelSums pair_sums(const GroupSums& reduced, double peak) {
    check_partners(reduced);
    KernelSums sums;
    sums.pair_sum = peak * reduced.sum;
    sums.weight_sum = reduced.weight;
    sums.pairs = reduced.count;
    return sums;
  }

  // check_resolution of the cost's sum: the pairs' and the self terms', in the kernels' unit.
  static void check_resolution(const KernelSums& sums, const KernelParams& params,
                               std::size_t points, double peak) {
    check_resolution((sums.pair_sum + sums.self_sum) / peak,
                     sums.pairs + (params.min_scan_gap == 0 ? points : 0));
  }
  // Each of `terms` terms is rounded once to a multiple of 2^-kFixBits of the peak, so a sum is
  // off by at most terms * 2^-(kFixBits + 1). Where the terms are so small (covariances far
  // wider than the kernel) that this exceeds kMaxRoundingError of the sum, refuse it rather
  // than return a cost that rounding made (0 at worst, an infinite entropy).
  static void check_resolution(double sum, std::uint64_t terms) {
    if (terms == 0) return;
    const double bound = std::ldexp(static_cast<double>(terms), -(kFixBits + 1));
    if (bound <= kMaxRoundingError * sum) return;
    char buf[256];
    if (sum > 0) {
      std::snprintf(buf, sizeof buf,
                    "the exact sums round each term to 2^-%d of the kernel's peak, and %llu "
                    "terms add up to %.3g of it, so rounding could move the sum by %.2g of itself",
                    kFixBits, static_cast<unsigned long long>(terms), sum, bound / sum);
    } else {
      std::snprintf(buf, sizeof buf,
                    "the exact sums round each term to 2^-%d of the kernel's peak, and all %llu "
                    "terms rounded to 0",
                    kFixBits, static_cast<unsigned long long>(terms));
    }
    throw Error(std::string("OpenCL: the Gaussian terms are too small: ") + buf +
                ". The points' covariances are far wider than the kernel: narrow "
                "--pose-sigma-pos, --pose-sigma-rot-deg or --range-sigma, or use --backend cpu");
  }

  static void check_partners(const GroupSums& sums) {
    if (sums.flagged == 0) return;
    throw Error("OpenCL: " + std::to_string(sums.flagged) + " point(s) have " +
                std::to_string(kMaxPartners) +
                " or more partners within the radius, more than the exact sums allow; use a "
                "smaller radius or thin the log (--thin)");
  }

  // Room for `groups` groups' partials: four exact halves and two counts each (reduce_group).
  void ensure_partials(std::size_t groups) {
    reserve(&partial_fixed_, &partial_fixed_capacity_, 4 * groups * sizeof(cl_ulong),
            CL_MEM_WRITE_ONLY);
    reserve(&partial_counts_, &partial_counts_capacity_, 2 * groups * sizeof(cl_uint),
            CL_MEM_WRITE_ONLY);
  }

  // FORM_* of rqe_grid.cl.
  cl_int kernel_form(const KernelParams& params) const {
    if (params.metric) return 2;
    return grid_.isotropic ? 1 : 0;
  }

  // N(0; 2 sigma^2 I): the kernels' unit.
  static double isotropic_peak(double sigma) {
    const double s2 = 2 * sigma * sigma;
    return 1 / std::sqrt(std::pow(2 * M_PI, 3) * s2 * s2 * s2);
  }

  void run(cl::Kernel& kernel, std::size_t groups) {
    rt_->queue.enqueueNDRangeKernel(kernel, cl::NullRange, cl::NDRange(groups * wg_),
                                    cl::NDRange(wg_));
  }

  // The groups' exact partials added as 32-bit halves (no total can overflow: a work-item's sum
  // is below 2^63 and there are fewer than 2^31 of them), then carried into one representation,
  // so the result is the same bits whatever the order of the terms.
  GroupSums read_partials(const cl::Buffer& fixed, const cl::Buffer& counts, std::size_t groups) {
    host_fixed_.resize(4 * groups);
    host_counts_.resize(2 * groups);
    rt_->queue.enqueueReadBuffer(fixed, CL_FALSE, 0, 4 * groups * sizeof(cl_ulong),
                                 host_fixed_.data());
    rt_->queue.enqueueReadBuffer(counts, CL_TRUE, 0, 2 * groups * sizeof(cl_uint),
                                 host_counts_.data());
    std::uint64_t halves[4] = {0, 0, 0, 0};
    GroupSums out;
    for (std::size_t g = 0; g < groups; ++g) {
      for (int k = 0; k < 4; ++k) halves[k] += host_fixed_[4 * g + k];
      out.count += host_counts_[2 * g];
      out.flagged += host_counts_[2 * g + 1];
    }
    const auto value = [](std::uint64_t high, std::uint64_t low) {
      high += low >> 32;
      low &= 0xffffffffu;
      return std::ldexp(std::ldexp(static_cast<double>(high), 32) + static_cast<double>(low),
                        -kFixBits);
    };
    out.sum = value(halves[0], halves[1]);
    out.weight = value(halves[2], halves[3]);
    return out;
  }

  int wg_;
  int cell_reach_;  // 0: the grid chooses (CellGrid::choose_next_reach)
  std::shared_ptr<Runtime> rt_;
  cl::Kernel pair_kernel_, self_kernel_, grid_kernel_, point_means_kernel_;
  cl::Kernel pair_point_kernel_, grid_point_sums_kernel_;  // none without 64-bit atomics
  cl::Buffer groups_;
  std::size_t groups_capacity_ = 0;
  cl::Buffer point_sums_, point_counts_;
  std::size_t point_sums_capacity_ = 0, point_counts_capacity_ = 0;
  std::string device_name_;
  cl::Buffer points_, covariances_, first_, second_, partial_fixed_, partial_counts_;
  cl::Buffer scans_, cell_keys_, point_cell_, partial_self_, partial_self_counts_;
  cl::Buffer rows_, x0_;
  std::size_t rows_capacity_ = 0, x0_capacity_ = 0;
  std::size_t scans_capacity_ = 0, cell_keys_capacity_ = 0, point_cell_capacity_ = 0,
              partial_self_capacity_ = 0, partial_self_counts_capacity_ = 0;
  CellGrid grid_;
  std::uint64_t device_cov_tag_ = 0;  // the grid's cov_tag that covariances_ holds (0: none)
  bool grid_on_device_ = false;       // the grid's structure buffers hold grid_'s
  bool x0_is_points_ = true;          // no skin: the kernels' x0 is points_' x block
  std::size_t points_capacity_ = 0, covariances_capacity_ = 0, first_capacity_ = 0,
              second_capacity_ = 0, partial_fixed_capacity_ = 0, partial_counts_capacity_ = 0;
  const PairList* uploaded_list_ = nullptr;
  std::uint64_t uploaded_version_ = 0;
  const PairList* counted_list_ = nullptr;  // most_listed_partners' last list
  std::uint64_t counted_version_ = 0, counted_most_ = 0;
  std::vector<cl_ulong> host_fixed_;
  std::vector<cl_uint> host_counts_;
};

}  // namespace

std::unique_ptr<CostBackend> make_opencl_backend(const OpenClOptions& options) {
  return std::make_unique<OpenClBackend>(options);
}

std::vector<OpenClDeviceInfo> list_opencl_devices() {
  std::vector<OpenClDeviceInfo> out;
  try {
    const auto list = platforms();
    for (std::size_t p = 0; p < list.size(); ++p) {
      std::vector<cl::Device> devices;
      try {
        list[p].getDevices(CL_DEVICE_TYPE_ALL, &devices);
      } catch (const cl::Error& e) {
        if (e.err() == CL_DEVICE_NOT_FOUND) continue;
        throw;
      }
      for (std::size_t d = 0; d < devices.size(); ++d) {
        OpenClDeviceInfo info;
        info.platform = static_cast<int>(p);
        info.device = static_cast<int>(d);
        info.platform_name = list[p].getInfo<CL_PLATFORM_NAME>();
        info.device_name = devices[d].getInfo<CL_DEVICE_NAME>();
        const auto type = devices[d].getInfo<CL_DEVICE_TYPE>();
        info.type = (type & CL_DEVICE_TYPE_GPU)           ? "GPU"
                    : (type & CL_DEVICE_TYPE_CPU)         ? "CPU"
                    : (type & CL_DEVICE_TYPE_ACCELERATOR) ? "accelerator"
                                                          : "other";
        info.double_precision = has_double(devices[d]);
        info.compute_units = devices[d].getInfo<CL_DEVICE_MAX_COMPUTE_UNITS>();
        info.global_memory = devices[d].getInfo<CL_DEVICE_GLOBAL_MEM_SIZE>();
        out.push_back(info);
      }
    }
  } catch (const cl::Error& e) {
    fail(e);
  }
  return out;
}

}  // namespace rqecal
