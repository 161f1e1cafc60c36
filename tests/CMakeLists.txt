find_package(GTest REQUIRED)
include(GoogleTest)

file(GLOB_RECURSE PREMAMBA_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(premamba_tests ${PREMAMBA_TEST_SOURCES})
target_include_directories(premamba_tests PRIVATE ${PROJECT_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})
target_link_libraries(premamba_tests PRIVATE premamba GTest::gtest_main ZLIB::ZLIB ${HDF5_C_LIBRARIES})
# Tests read ../shared (next to the checkout) in place and need the CLI for end-to-end cases.
target_compile_definitions(premamba_tests PRIVATE
  PREMAMBA_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  PREMAMBA_CLI="$<TARGET_FILE:premamba_cli>")
add_dependencies(premamba_tests premamba_cli)
gtest_discover_tests(premamba_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
