# Policy tests on a tiny synthetic model (exported in-process): zero allocations in infer(), bad inputs, determinism
# across thread counts / task cache / capture, arena-size refusal.
add_executable(lewam_policy_test test_policy.cpp)
target_link_libraries(lewam_policy_test PRIVATE lewam_model lewam_exporter lewam_test_alloc_counter GTest::gtest_main)
target_include_directories(lewam_policy_test PRIVATE ${PROJECT_SOURCE_DIR}/runtime/model/src)  # backend.h (buffer sizes)
lewam_target_defaults(lewam_policy_test)
# Not "arm64": under qemu these take ~10 s each; the arm64 preset covers the model through the parity tests.
lewam_gtest(lewam_policy_test "model." "sanitize;tsan")

# The world-model monitor's model side (predict_future / observed_features): statuses, a file without the head,
# zero allocations, no effect on the next chunk; its values against the oracle are the parity tests' (--future).
add_executable(lewam_world_model_test test_world_model.cpp)
target_link_libraries(lewam_world_model_test PRIVATE lewam_model lewam_exporter lewam_test_alloc_counter
  GTest::gtest_main)
lewam_target_defaults(lewam_world_model_test)
lewam_gtest(lewam_world_model_test "model." "sanitize;tsan")

# Hostile weight files (NaN/Inf that pass the checksums, bad action stats) and a file changing under a policy.
add_executable(lewam_hostile_weights_test test_hostile_weights.cpp ${PROJECT_SOURCE_DIR}/tests/format/tiny_file.cpp)
target_link_libraries(lewam_hostile_weights_test PRIVATE lewam_model lewam_exporter GTest::gtest_main)
target_include_directories(lewam_hostile_weights_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/common)  # temp_files.h
lewam_target_defaults(lewam_hostile_weights_test)
lewam_gtest(lewam_hostile_weights_test "model." "sanitize")

# Smoke run of the benchmark CLI on the demo weights (built by weights/); the real benchmark is not a ctest test.
add_test(NAME model.lewam_bench_smoke COMMAND lewam-bench --weights ${LEWAM_SHARE_DIR}/demo.lwm --iterations 1)
set_tests_properties(model.lewam_bench_smoke PROPERTIES LABELS "arm64" TIMEOUT 120)
# Smoke run of the kernel micro-benchmarks, warm and cold weights (256 MB of copies), 1 and 2 threads: they run and
# print "% peak"; their times are not checked.
if(LEWAM_BUILD_BENCH)
  add_test(NAME model.kernel_bench_smoke COMMAND lewam-kernel-bench --benchmark_min_time=0.01
           "--benchmark_filter=BM_Gemm/M:32/N:1280/K:5120/bf16:1|BM_GemmCold/M:32/N:1280/K:5120/threads")
  set_tests_properties(model.kernel_bench_smoke PROPERTIES TIMEOUT 120
    PASS_REGULAR_EXPRESSION "BM_GemmCold/M:32/N:1280/K:5120/threads:2/real_time .*% peak")
  # the int8 GEMM, cold, 1 and 2 threads (GOP/s; "% peak" only where the int8 path has a probe)
  add_test(NAME model.kernel_bench_i8_smoke COMMAND lewam-kernel-bench --benchmark_min_time=0.01
           "--benchmark_filter=BM_GemmI8Cold/M:32/N:1280/K:5120/threads")
  set_tests_properties(model.kernel_bench_i8_smoke PROPERTIES TIMEOUT 120
    PASS_REGULAR_EXPRESSION "BM_GemmI8Cold/M:32/N:1280/K:5120/threads:2/real_time .*GOP/s")
endif()
# Strict numbers: std::stoi took "2.7" as 2; the --isa list in the usage names what works.
add_test(NAME model.lewam_bench_strict_iterations COMMAND lewam-bench --iterations 2.7)
set_tests_properties(model.lewam_bench_strict_iterations PROPERTIES LABELS "sanitize"
  PASS_REGULAR_EXPRESSION "--iterations: expected an integer in \\[1, 1000000\\], got '2.7'")
add_test(NAME model.lewam_bench_strict_threads COMMAND lewam-bench --threads -3)
set_tests_properties(model.lewam_bench_strict_threads PROPERTIES LABELS "sanitize"
  PASS_REGULAR_EXPRESSION "--threads: expected an integer in \\[1, 16\\], got '-3'")
# --backend on the three CLIs: an unknown name is a usage error naming the choices; the chosen backend is printed.
add_test(NAME model.cli_backend_bench_bad COMMAND lewam-bench --backend cuda)
add_test(NAME model.cli_backend_infer_bad COMMAND lewam-infer --backend cuda --weights x --head x --left x --right x --task 0)
add_test(NAME model.cli_backend_run_bad COMMAND lewam-run --backend cuda)
set_tests_properties(model.cli_backend_bench_bad model.cli_backend_infer_bad model.cli_backend_run_bad PROPERTIES
  LABELS "sanitize" PASS_REGULAR_EXPRESSION "--backend: expected cpu, gles or auto, got 'cuda'")
add_test(NAME model.cli_backend_bench_cpu COMMAND lewam-bench --weights ${LEWAM_SHARE_DIR}/demo.lwm --iterations 1
                                                  --backend cpu)
set_tests_properties(model.cli_backend_bench_cpu PROPERTIES LABELS "sanitize" TIMEOUT 120
  PASS_REGULAR_EXPRESSION "backend cpu \\((portable|avx2|avx512f|avx512bf16|neon|neonbf16), 2 threads\\)")
# The encoder and the Euler step by part (CPU: a synchronous backend, so each part is timed), with % of the bound.
add_test(NAME model.lewam_bench_euler_parts COMMAND lewam-bench --weights ${LEWAM_SHARE_DIR}/demo.lwm --iterations 1
                                                    --backend cpu)
set_tests_properties(model.lewam_bench_euler_parts PROPERTIES TIMEOUT 120
  PASS_REGULAR_EXPRESSION "encoder by part .*  norm_mlp +[0-9.]+ +[0-9.]+ +[0-9.]+ +[0-9.]+% compute.*euler step by part .*  attention_out +[0-9.]+ +[0-9.]+ +[0-9.]+ +[0-9.]+% compute.*  between parts")
add_test(NAME model.lewam_bench_usage_isa COMMAND lewam-bench --help)
set_tests_properties(model.lewam_bench_usage_isa PROPERTIES LABELS "sanitize"
  PASS_REGULAR_EXPRESSION "--isa portable\\|avx2\\|avx512f\\|avx512bf16\\|neon")

if(NOT CMAKE_CROSSCOMPILING)
  add_executable(lewam_infer_cli_test test_infer_cli.cpp)
  target_link_libraries(lewam_infer_cli_test PRIVATE lewam_exporter ${OpenCV_LIBS} nlohmann_json::nlohmann_json
    GTest::gtest_main)
  target_include_directories(lewam_infer_cli_test PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(lewam_infer_cli_test PRIVATE LEWAM_INFER_EXE="$<TARGET_FILE:lewam-infer>")
  add_dependencies(lewam_infer_cli_test lewam-infer)
  target_include_directories(lewam_infer_cli_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/common)  # cli_run.h
  lewam_target_defaults(lewam_infer_cli_test)
  lewam_gtest(lewam_infer_cli_test "model.infer_cli." "sanitize")
endif()

# The CPU backend against outputs saved from the code before the backend seam (bit for bit, every ISA path).
add_executable(lewam_backend_golden_test test_backend_golden.cpp)
target_link_libraries(lewam_backend_golden_test PRIVATE lewam_model lewam_exporter GTest::gtest)
target_compile_definitions(lewam_backend_golden_test PRIVATE
  LEWAM_GOLDEN_FILE="${CMAKE_CURRENT_SOURCE_DIR}/golden/cpu_before_seam.txt")
lewam_target_defaults(lewam_backend_golden_test)
lewam_gtest(lewam_backend_golden_test "model." "sanitize")
