#pragma once
// Work split over the host's two halves. On PoCL the OpenCL device is the same CPU and waits
// while the host prepares an evaluation, so host loops over points run on two threads; each
// half's results are the same as one thread's, bit for bit.
#include <cstddef>
#include <thread>

namespace rqecal {

// Calls work(begin, end) for [0, middle) on a second thread and [middle, n) on this one; below
// `min_parallel` items, once for [0, n) (a thread's start costs more there).
template <typename Work>
void in_two_halves(std::size_t n, std::size_t min_parallel, const Work& work) {
  if (n < min_parallel) {
    work(std::size_t{0}, n);
    return;
  }
  const std::size_t middle = n / 2;
  std::thread first([&] { work(std::size_t{0}, middle); });
  work(middle, n);
  first.join();
}

}  // namespace rqecal
