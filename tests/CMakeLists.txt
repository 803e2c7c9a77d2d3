find_package(GTest REQUIRED)
include(GoogleTest)

add_executable(rqecal_tests
  test_geometry.cpp
  test_jacobian.cpp
  test_neighbours.cpp
  test_cost.cpp
  test_io.cpp
  test_cli.cpp
  test_calibrate.cpp
  test_simulate.cpp
  test_pose_correction.cpp
  test_plane_refinement.cpp
  test_reduced_normal_equations.cpp
  test_plane_fit.cpp
  test_voxel_sort.cpp)
target_include_directories(rqecal_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/host)
target_link_libraries(rqecal_tests PRIVATE rqecal GTest::gtest GTest::gtest_main
                      nlohmann_json::nlohmann_json)
target_compile_definitions(rqecal_tests PRIVATE
  RQECAL_CLI="$<TARGET_FILE:rqecal_cli>"
  RQECAL_EXAMPLES="${PROJECT_SOURCE_DIR}/examples")
add_dependencies(rqecal_tests rqecal_cli)
gtest_discover_tests(rqecal_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
