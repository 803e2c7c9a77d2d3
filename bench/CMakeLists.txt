find_package(benchmark REQUIRED)

add_executable(bench_cost bench_cost.cpp)
target_link_libraries(bench_cost PRIVATE rqecal benchmark::benchmark)

add_executable(paper_study paper_study.cpp)
target_link_libraries(paper_study PRIVATE rqecal CLI11::CLI11)
