find_package(benchmark REQUIRED)

add_executable(bench_cost bench_cost.cpp)
target_link_libraries(bench_cost PRIVATE rqecal benchmark::benchmark)

add_executable(paper_study paper_study.cpp)
target_link_libraries(paper_study PRIVATE rqecal_cost_flags)

# The reduced paper study: seed 1 of each environment, 10 s, 1 degree beams, default pipeline;
# every error under a fixed bound: x,y,z mm, roll,pitch,yaw deg, scale 1e-3. The bounds are 2x
# the largest error measured over the five environments (bench/RESULTS.md; 2x leaves room for
# another CPU's rounding), looser than the paper's table: they catch regressions, they do not
# claim the paper's accuracy. y's was re-set by the same rule when the coarse stages' strides
# doubled, z's when the partner floor became the default (Plane City's z 55 mm on this one log),
# and all seven when the plane kernel did (its largest: x 4.0, y 8.6, z 53 mm, roll 0.135,
# pitch 0.163, yaw 0.272 deg, scale 3.8e-3); the 10-seed studies judged those changes
# (bench/RESULTS.md). z's bound is above the start's 50 mm, so for z this guards against
# blow-ups only.
if(RQECAL_BUILD_TESTS)
  add_test(NAME paper_study_reduced
           COMMAND paper_study --seeds 1 --duration 10 --beam-deg 1
                   --max-errors 8,17,107,0.27,0.33,0.54,7.6
                   --out ${CMAKE_CURRENT_BINARY_DIR}/paper_study_reduced)
  set_tests_properties(paper_study_reduced PROPERTIES TIMEOUT 1200)
  # A simulation the environment cannot hold ends with the simulator's message (printed by
  # paper_study's own handler, not an uncaught exception's abort).
  add_test(NAME paper_study_refuses_motion_beyond_the_room
           COMMAND paper_study --envs room --seeds 1 --duration 1 --motion-translation 2
                   --out ${CMAKE_CURRENT_BINARY_DIR}/paper_study_refused)
  set_tests_properties(paper_study_refuses_motion_beyond_the_room PROPERTIES
                       PASS_REGULAR_EXPRESSION "^paper_study: invalid simulation options: motion_translation")
  # Refinement options it would refuse in every run are refused before the first (not a study of
  # unrefined runs).
  add_test(NAME paper_study_refuses_refinement_options
           COMMAND paper_study --envs room --seeds 1 --duration 1 --refine-rounds 0
                   --out ${CMAKE_CURRENT_BINARY_DIR}/paper_study_refused)
  set_tests_properties(paper_study_refuses_refinement_options PROPERTIES
                       PASS_REGULAR_EXPRESSION "^paper_study: the refinement's options: .*association_rounds")
endif()
