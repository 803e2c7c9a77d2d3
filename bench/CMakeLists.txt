find_package(benchmark REQUIRED)

add_executable(bench_cost bench_cost.cpp)
target_link_libraries(bench_cost PRIVATE rqecal benchmark::benchmark)

add_executable(paper_study paper_study.cpp)
target_link_libraries(paper_study PRIVATE rqecal CLI11::CLI11)

# The reduced paper study: one short log per environment, errors under fixed bounds (measured
# in bench/RESULTS.md, with margin; far looser than the paper's table).
if(RQECAL_BUILD_TESTS)
  add_test(NAME paper_study_reduced
           COMMAND paper_study --seeds 1 --duration 8 --beam-deg 1
                   --max-errors ${RQECAL_STUDY_BOUNDS}
                   --out ${CMAKE_CURRENT_BINARY_DIR}/paper_study_reduced)
  set_tests_properties(paper_study_reduced PROPERTIES TIMEOUT 1200)
endif()
