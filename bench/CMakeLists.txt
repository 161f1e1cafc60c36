find_package(benchmark REQUIRED)
add_executable(premamba_bench bench_decode.cpp bench_engine.cpp bench_esim.cpp bench_filters.cpp
               bench_ops.cpp)
target_include_directories(premamba_bench PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_link_libraries(premamba_bench PRIVATE premamba benchmark::benchmark)
target_compile_definitions(premamba_bench PRIVATE PREMAMBA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
