# lewam-kernel-bench (Google Benchmark micro-benchmarks) and lewam-bench (whole-model stage timings).
if(LEWAM_BUILD_BENCH)
  add_executable(lewam-kernel-bench kernel_bench.cpp)
  target_link_libraries(lewam-kernel-bench PRIVATE lewam_kernels benchmark::benchmark)
  lewam_target_defaults(lewam-kernel-bench)
endif()
if(TARGET lewam_model)
  add_executable(lewam-bench bench_main.cpp)
  # The exporter is added after runtime/, so test for it at generate time: with it, --synthetic exports on demand.
  target_link_libraries(lewam-bench PRIVATE lewam_model nlohmann_json::nlohmann_json
    $<TARGET_NAME_IF_EXISTS:lewam_exporter>)
  target_compile_definitions(lewam-bench PRIVATE $<$<TARGET_EXISTS:lewam_exporter>:LEWAM_BENCH_HAVE_EXPORTER=1>)
  lewam_target_defaults(lewam-bench)
  install(TARGETS lewam-bench RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()
