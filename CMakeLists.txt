cmake_minimum_required(VERSION 3.20)
project(rqecal VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(RQECAL_BUILD_TESTS "Build the tests" ON)
option(RQECAL_BUILD_BENCH "Build the benchmarks" ON)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCL REQUIRED)
find_package(NLopt REQUIRED)
# Debian ships the C library (NLopt::nlopt) and the C++ build (NLopt::nlopt_cxx); nlopt.hpp wraps
# either, and BOBYQA is in both.
if(TARGET NLopt::nlopt_cxx)
  set(RQECAL_NLOPT NLopt::nlopt_cxx)
else()
  set(RQECAL_NLOPT NLopt::nlopt)
endif()
find_package(flann REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(Threads REQUIRED)

# Kernels are real .cl files, embedded as strings; rebuilt when one changes.
file(GLOB RQECAL_KERNELS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/kernels/*.cl)
set(RQECAL_EMBEDDED ${CMAKE_CURRENT_BINARY_DIR}/generated/embedded_kernels.cpp)
string(REPLACE ";" "|" RQECAL_KERNEL_LIST "${RQECAL_KERNELS}")
add_custom_command(
  OUTPUT ${RQECAL_EMBEDDED}
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${RQECAL_EMBEDDED} "-DKERNELS=${RQECAL_KERNEL_LIST}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/EmbedKernels.cmake
  DEPENDS ${RQECAL_KERNELS} ${CMAKE_CURRENT_SOURCE_DIR}/cmake/EmbedKernels.cmake
  COMMENT "Embedding OpenCL kernels"
  VERBATIM)

add_library(rqecal
  host/geometry.cpp
  host/trajectory.cpp
  host/lidar.cpp
  host/io.cpp
  host/cloud.cpp
  host/neighbours.cpp
  host/cpu_backend.cpp
  host/cost.cpp
  host/planes.cpp
  host/calibrate.cpp
  host/pose_correction.cpp
  host/plane_fit.cpp
  host/plane_refinement.cpp
  host/reduced_normal_equations.cpp
  host/voxel_sort.cpp
  host/sweep.cpp
  host/opencl/opencl_backend.cpp
  host/sim/simulate.cpp
  ${RQECAL_EMBEDDED})
add_library(rqecal::rqecal ALIAS rqecal)
target_include_directories(rqecal
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/host)
target_compile_definitions(rqecal PRIVATE CL_TARGET_OPENCL_VERSION=120)
target_link_libraries(rqecal
  PUBLIC Eigen3::Eigen
  PRIVATE OpenCL::OpenCL ${RQECAL_NLOPT} flann::flann_cpp Threads::Threads)
target_compile_options(rqecal PRIVATE -Wall -Wextra -Wpedantic)

# The cost-model flags, shared by the CLI and bench/paper_study.
add_library(rqecal_cost_flags STATIC host/cli/cost_flags.cpp)
target_include_directories(rqecal_cost_flags PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/host)
target_link_libraries(rqecal_cost_flags PUBLIC rqecal CLI11::CLI11)
target_compile_options(rqecal_cost_flags PRIVATE -Wall -Wextra)

add_executable(rqecal_cli host/cli/main.cpp host/cli/commands.cpp host/cli/plot.cpp)
set_target_properties(rqecal_cli PROPERTIES OUTPUT_NAME rqecal)
target_link_libraries(rqecal_cli PRIVATE rqecal_cost_flags nlohmann_json::nlohmann_json)
target_compile_options(rqecal_cli PRIVATE -Wall -Wextra)

if(RQECAL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(RQECAL_BUILD_BENCH)
  add_subdirectory(bench)
endif()
