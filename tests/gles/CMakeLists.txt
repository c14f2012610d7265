# GLES backend tests (label "gles"; docs/gles.md): op-by-op parity against the CPU backend with f32 and bf16 weight
# files, the error cases, zero host allocations and no GL object creation per inference. Without a GPU they run on
# Mesa's llvmpipe (software GLES 3.2 through EGL_EXT_platform_device).
add_library(lewam_gles_test_util STATIC gles_test_util.cpp)
target_link_libraries(lewam_gles_test_util PUBLIC lewam_model lewam_exporter GTest::gtest)
target_include_directories(lewam_gles_test_util PUBLIC ${PROJECT_SOURCE_DIR}/runtime/model/src)
lewam_target_defaults(lewam_gles_test_util)

add_executable(lewam_gles_test test_gles_ops.cpp test_gles_errors.cpp)
target_link_libraries(lewam_gles_test PRIVATE lewam_gles_test_util GTest::gtest_main)
lewam_target_defaults(lewam_gles_test)
lewam_gtest(lewam_gles_test "gles." "gles" PROPERTIES TIMEOUT 120)

# Provoked environments: glvnd finds no EGL vendor library (no EGL display at all), and Mesa caps GLES at 3.0.
add_test(NAME gles.env.no_egl_display COMMAND lewam_gles_test --gtest_filter=GlesEnvironment.NoEglDisplay)
set_tests_properties(gles.env.no_egl_display PROPERTIES LABELS "gles" TIMEOUT 120
  ENVIRONMENT "LEWAM_GLES_EXPECT=no_display;__EGL_VENDOR_LIBRARY_FILENAMES=/nonexistent/lewam-no-vendor.json"
  FAIL_REGULAR_EXPRESSION "SKIPPED")
add_test(NAME gles.env.no_gles31 COMMAND lewam_gles_test --gtest_filter=GlesEnvironment.NoGles31)
set_tests_properties(gles.env.no_gles31 PROPERTIES LABELS "gles" TIMEOUT 120
  ENVIRONMENT "LEWAM_GLES_EXPECT=no_gles31;MESA_GLES_VERSION_OVERRIDE=3.0")

# Zero allocations (a replaced operator new counts every call) and no glGen*/glCreate* per inference.
add_executable(lewam_gles_alloc_test test_gles_alloc.cpp)
target_link_libraries(lewam_gles_alloc_test PRIVATE lewam_gles_test_util lewam_test_alloc_counter GTest::gtest_main)
lewam_target_defaults(lewam_gles_alloc_test)
lewam_gtest(lewam_gles_alloc_test "gles." "gles" PROPERTIES TIMEOUT 120)

# lewam-run on the GLES backend drives the two simulated arms with the demo weights; with a context reset injected
# after the warm-up (LEWAM_GLES_TEST_RESET_AFTER: the 60th host wait), every later inference fails (backend_failed)
# and the control loop holds, then stops (exit 3, watchdog).
add_test(NAME gles.lewam_run_sim COMMAND lewam-run --backend gles --duration 4)
set_tests_properties(gles.lewam_run_sim PROPERTIES LABELS "gles" TIMEOUT 120
  PASS_REGULAR_EXPRESSION "backend gles \\(.*policy error 0.*stop sequence +hold ok"
  FAIL_REGULAR_EXPRESSION "policy error [1-9]")
add_test(NAME gles.lewam_run_lost_context COMMAND lewam-run --backend gles --duration 10)
set_tests_properties(gles.lewam_run_lost_context PROPERTIES LABELS "gles" TIMEOUT 120
  ENVIRONMENT "LEWAM_GLES_TEST_RESET_AFTER=60"
  PASS_REGULAR_EXPRESSION "policy error [1-9][0-9]*.*stop sequence +hold ok")
