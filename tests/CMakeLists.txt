find_package(GTest REQUIRED)
include(GoogleTest)

file(GLOB_RECURSE PREMAMBA_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(premamba_tests ${PREMAMBA_TEST_SOURCES})
target_include_directories(premamba_tests PRIVATE ${PROJECT_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})
target_link_libraries(premamba_tests PRIVATE premamba premamba_cli_common GTest::gtest_main ZLIB::ZLIB PkgConfig::ZSTD
                      ${HDF5_C_LIBRARIES})
# Tests read ../shared (next to the checkout) in place and need the CLI for end-to-end cases.
target_compile_definitions(premamba_tests PRIVATE
  PREMAMBA_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  PREMAMBA_CLI="$<TARGET_FILE:premamba_cli>")
add_dependencies(premamba_tests premamba_cli)
gtest_discover_tests(premamba_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)

# The Python bindings' suite (tests/python, pytest), one ctest entry per file so that they run in
# parallel with the rest; it compares the bindings with the CLI on the same files.
if(PREMAMBA_BUILD_PYTHON)
  file(GLOB PREMAMBA_PY_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/python/test_*.py)
  foreach(t ${PREMAMBA_PY_TESTS})
    get_filename_component(name ${t} NAME_WE)
    add_test(NAME python.${name}
      COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${t})
    set_tests_properties(python.${name} PROPERTIES TIMEOUT 900
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;PREMAMBA_CLI=$<TARGET_FILE:premamba_cli>")
  endforeach()
endif()
