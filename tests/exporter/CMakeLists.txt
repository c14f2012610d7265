# Exporter tests: hand-written upstream-layout checkpoints (tiny_checkpoint.*), safetensors reader, CLI smoke tests.
add_executable(lewam_exporter_tests test_export.cpp test_export_layouts.cpp test_safetensors.cpp tiny_checkpoint.cpp)
target_link_libraries(lewam_exporter_tests PRIVATE lewam_exporter GTest::gtest_main)
lewam_target_defaults(lewam_exporter_tests)
lewam_gtest(lewam_exporter_tests "exporter." "exporter;sanitize;arm64")

add_test(NAME exporter.cli_synthetic_tiny
  COMMAND lewam-export --synthetic tiny --seed 3 --dtype bf16 --steps 4 -o ${CMAKE_CURRENT_BINARY_DIR}/cli_tiny.lwm)
add_test(NAME exporter.cli_usage_error COMMAND lewam-export --synthetic huge -o ${CMAKE_CURRENT_BINARY_DIR}/x.lwm)
add_test(NAME exporter.cli_missing_dir COMMAND lewam-export /nonexistent/ckpt -o ${CMAKE_CURRENT_BINARY_DIR}/y.lwm)
set_tests_properties(exporter.cli_usage_error exporter.cli_missing_dir PROPERTIES WILL_FAIL TRUE)
set_tests_properties(exporter.cli_missing_dir PROPERTIES PASS_REGULAR_EXPRESSION "/nonexistent/ckpt: not a directory"
  WILL_FAIL FALSE)
# --encoder replaces a part of a checkpoint folder: with --synthetic it is a usage error (exit 2). --stats works with
# both (a synthetic model with a robot's action statistics); a missing stats file is named.
add_test(NAME exporter.cli_encoder_needs_a_checkpoint
  COMMAND lewam-export --synthetic tiny --encoder enc -o ${CMAKE_CURRENT_BINARY_DIR}/z.lwm)
set_tests_properties(exporter.cli_encoder_needs_a_checkpoint PROPERTIES
  PASS_REGULAR_EXPRESSION "--encoder applies to CHECKPOINT_DIR only")
add_test(NAME exporter.cli_synthetic_stats_missing
  COMMAND lewam-export --synthetic tiny --stats ${CMAKE_CURRENT_BINARY_DIR}/no-such-stats.json
          -o ${CMAKE_CURRENT_BINARY_DIR}/z.lwm)
set_tests_properties(exporter.cli_synthetic_stats_missing PROPERTIES
  PASS_REGULAR_EXPRESSION "no-such-stats.json: cannot open")
# The shipped statistics of the simulated platform export.
add_test(NAME exporter.cli_synthetic_sim_stats
  COMMAND lewam-export --synthetic tiny --stats ${PROJECT_SOURCE_DIR}/weights/piper-sim-stats.json --quiet
          -o ${CMAKE_CURRENT_BINARY_DIR}/sim_stats.lwm)
set_tests_properties(exporter.cli_synthetic_tiny exporter.cli_usage_error exporter.cli_missing_dir
  exporter.cli_encoder_needs_a_checkpoint exporter.cli_synthetic_stats_missing exporter.cli_synthetic_sim_stats
  PROPERTIES
  LABELS "exporter;sanitize;arm64")

# lewam-export as a program (strict numbers, signals): runs the host binary, so not under qemu.
if(NOT CMAKE_CROSSCOMPILING)
  add_executable(lewam_export_cli_test test_export_cli.cpp)
  target_link_libraries(lewam_export_cli_test PRIVATE GTest::gtest_main)
  target_compile_definitions(lewam_export_cli_test PRIVATE LEWAM_EXPORT_EXE="$<TARGET_FILE:lewam-export>")
  add_dependencies(lewam_export_cli_test lewam-export)
  target_include_directories(lewam_export_cli_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/common)  # cli_run.h
  lewam_target_defaults(lewam_export_cli_test)
  lewam_gtest(lewam_export_cli_test "exporter.cli." "exporter;sanitize")
endif()
