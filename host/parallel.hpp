#pragma once
// Work split over the host's two halves. On PoCL the OpenCL device is the same CPU and waits
// while the host prepares an evaluation, so host loops over points run on two threads; each
// half's results are the same as one thread's, bit for bit.
#include <cstddef>
#include <thread>

namespace rqecal {

// Clouds of fewer points than this are handled on one thread: a thread's start costs more there.
constexpr std::size_t kParallelPoints = 50000;

// Calls work(half, begin, end) for half 0, [0, middle), on a second thread and half 1,
// [middle, n), on this one, or once as half 0 for [0, n) unless `parallel`. The index lets each
// half keep its own results (a half may be empty).
template <typename Work>
void in_indexed_halves(std::size_t n, bool parallel, const Work& work) {
  if (!parallel) {
    work(0, std::size_t{0}, n);
    return;
  }
  const std::size_t middle = n / 2;
  std::thread first([&] { work(0, std::size_t{0}, middle); });
  work(1, middle, n);
  first.join();
}

// Calls work(begin, end) for each half, as in_indexed_halves.
template <typename Work>
void in_two_halves(std::size_t n, bool parallel, const Work& work) {
  in_indexed_halves(n, parallel,
                    [&](int, std::size_t begin, std::size_t end) { work(begin, end); });
}

}  // namespace rqecal
