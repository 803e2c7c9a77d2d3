#include "rqecal/neighbours.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <flann/flann.hpp>
#include <limits>
#include <thread>

#include "rqecal/error.hpp"

namespace rqecal {
namespace {

// Collects the neighbours j > i of one query i. FLANN keeps a result only if its squared distance
// is below worstDist(); returning the next double above r^2 makes the radius inclusive.
class UpperNeighbours : public flann::ResultSet<double> {
 public:
  UpperNeighbours(double radius_squared, std::vector<std::uint32_t>* out)
      : worst_(std::nextafter(radius_squared, std::numeric_limits<double>::infinity())),
        out_(out) {}
  void reset(std::size_t query) { query_ = query; }
  bool full() const override { return true; }
  void addPoint(double /*dist*/, std::size_t index) override {
    if (index > query_) out_->push_back(static_cast<std::uint32_t>(index));
  }
  double worstDist() const override { return worst_; }

 private:
  double worst_;
  std::vector<std::uint32_t>* out_;
  std::size_t query_ = 0;
};

struct Chunk {
  std::vector<std::uint32_t> first, second;
};

}  // namespace

void radius_pairs(const std::vector<Eigen::Vector3d>& points, double radius, PairList* pairs,
                  int threads) {
  if (points.size() >= std::numeric_limits<std::uint32_t>::max()) {
    throw Error("too many points for 32-bit pair indices: " + std::to_string(points.size()));
  }
  pairs->first.clear();
  pairs->second.clear();
  ++pairs->version;
  if (points.empty()) return;

  const flann::Matrix<double> data(const_cast<double*>(points.front().data()), points.size(), 3);
  flann::KDTreeSingleIndex<flann::L2<double>> index(data, flann::KDTreeSingleIndexParams(10));
  index.buildIndex();
  const double radius_squared = radius * radius;  // FLANN's L2 is squared

  const std::size_t n = points.size();
  std::size_t workers = threads > 0 ? threads : std::max(1u, std::thread::hardware_concurrency());
  workers = std::min<std::size_t>(workers, std::max<std::size_t>(1, n / 4096));
  std::vector<Chunk> chunks(workers);
  auto search_range = [&](std::size_t w) {
    const std::size_t begin = n * w / workers, end = n * (w + 1) / workers;
    Chunk& chunk = chunks[w];
    UpperNeighbours result(radius_squared, &chunk.second);
    const flann::SearchParams params(flann::FLANN_CHECKS_UNLIMITED, 0.0f, false);
    for (std::size_t i = begin; i < end; ++i) {
      const std::size_t start = chunk.second.size();
      result.reset(i);
      index.findNeighbors(result, points[i].data(), params);
      std::sort(chunk.second.begin() + start, chunk.second.end());
      chunk.first.resize(chunk.second.size(), static_cast<std::uint32_t>(i));
    }
  };
  std::vector<std::exception_ptr> errors(workers);
  auto search = [&](std::size_t w) {
    try {
      search_range(w);
    } catch (...) {
      errors[w] = std::current_exception();  // rethrown on the calling thread
    }
  };
  std::vector<std::thread> pool;
  for (std::size_t w = 1; w < workers; ++w) pool.emplace_back(search, w);
  search(0);
  for (auto& t : pool) t.join();
  for (const auto& e : errors) {
    if (e) std::rethrow_exception(e);
  }

  std::size_t total = 0;
  for (const Chunk& c : chunks) total += c.first.size();
  pairs->first.reserve(total);
  pairs->second.reserve(total);
  for (const Chunk& c : chunks) {
    pairs->first.insert(pairs->first.end(), c.first.begin(), c.first.end());
    pairs->second.insert(pairs->second.end(), c.second.begin(), c.second.end());
  }
}

}  // namespace rqecal
