#pragma once
// The kernels/*.cl sources, embedded at build time (cmake/EmbedKernels.cmake).
#include <map>
#include <string>

namespace rqecal::opencl {

// File name (e.g. "rqe_sum.cl") to source.
const std::map<std::string, std::string>& embedded_kernels();

}  // namespace rqecal::opencl
