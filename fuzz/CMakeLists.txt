# One fuzz target per binary reader. With -DPREMAMBA_FUZZ=ON (clang, scripts/fuzz.sh, usually with
# -DPREMAMBA_IO_ONLY=ON: the I/O library alone, sanitized) they link libFuzzer; otherwise they
# link the mutation driver and ctest runs each for a few seconds. They link only premamba_io
# (no LibTorch); the toy scene that makes their seeds is compiled in.
set(PREMAMBA_FUZZ_FORMATS npy npz text evt2 evt3 dat aedat4 hdf5)
set(PREMAMBA_FUZZ_SECONDS 4 CACHE STRING "seconds each fuzz smoke test runs under ctest")
foreach(fmt ${PREMAMBA_FUZZ_FORMATS})
  if(PREMAMBA_FUZZ)
    add_executable(fuzz_${fmt} fuzz_reader.cpp ${PROJECT_SOURCE_DIR}/src/sim/toy_scene.cpp)
    target_compile_options(fuzz_${fmt} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_options(fuzz_${fmt} PRIVATE -fsanitize=fuzzer,address,undefined)
  else()
    add_executable(fuzz_${fmt} fuzz_reader.cpp mutation_driver.cpp
                               ${PROJECT_SOURCE_DIR}/src/sim/toy_scene.cpp)
    if(PREMAMBA_BUILD_TESTS)
      add_test(NAME fuzz_smoke_${fmt} COMMAND fuzz_${fmt} --seconds ${PREMAMBA_FUZZ_SECONDS})
      set_tests_properties(fuzz_smoke_${fmt} PROPERTIES TIMEOUT 120)
    endif()
  endif()
  target_compile_definitions(fuzz_${fmt} PRIVATE PREMAMBA_FUZZ_FORMAT="${fmt}"
                                                 PREMAMBA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_link_libraries(fuzz_${fmt} PRIVATE premamba_io)
endforeach()
