# lewam-kernel-bench (Google Benchmark micro-benchmarks) and lewam-bench (whole-model stage timings).
if(LEWAM_BUILD_BENCH)
  add_executable(lewam-kernel-bench kernel_bench.cpp)
  target_link_libraries(lewam-kernel-bench PRIVATE lewam_kernels benchmark::benchmark)
  lewam_target_defaults(lewam-kernel-bench)
endif()
# lewam-bench is an application: it may use the exporter (--synthetic exports the synthetic model on demand); the
# runtime libraries it measures do not depend on it.
add_executable(lewam-bench bench_main.cpp)
target_link_libraries(lewam-bench PRIVATE lewam_model lewam_exporter nlohmann_json::nlohmann_json)
lewam_target_defaults(lewam-bench)
install(TARGETS lewam-bench RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
