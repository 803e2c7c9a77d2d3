#pragma once
// Work split over the host's two halves. On PoCL the OpenCL device is the same CPU and waits
// while the host prepares an evaluation, so host loops over points run on two threads; each
// half's results are the same as one thread's, bit for bit.
#include <cstddef>
#include <thread>

namespace rqecal {

// Clouds of fewer points than this are handled on one thread: a thread's start costs more there.
constexpr std::size_t kParallelPoints = 50000;

// Calls work(begin, end) for [0, middle) on a second thread and [middle, n) on this one, or once
// for [0, n) unless `parallel`.
template <typename Work>
void in_two_halves(std::size_t n, bool parallel, const Work& work) {
  if (!parallel) {
    work(std::size_t{0}, n);
    return;
  }
  const std::size_t middle = n / 2;
  std::thread first([&] { work(std::size_t{0}, middle); });
  work(middle, n);
  first.join();
}

}  // namespace rqecal
