find_package(benchmark REQUIRED)
add_executable(premamba_bench bench_decode.cpp bench_engine.cpp bench_esim.cpp bench_filters.cpp)
target_link_libraries(premamba_bench PRIVATE premamba benchmark::benchmark)
target_compile_definitions(premamba_bench PRIVATE PREMAMBA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
