find_package(benchmark REQUIRED)

add_executable(bench_cost bench_cost.cpp)
target_link_libraries(bench_cost PRIVATE rqecal benchmark::benchmark)
