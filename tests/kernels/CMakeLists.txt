# Kernel tests: every kernel against its scalar reference on each ISA path the CPU has, plus the thread pool.
add_executable(lewam_kernels_test test_kernels.cpp)
target_link_libraries(lewam_kernels_test PRIVATE lewam_kernels GTest::gtest_main)
lewam_target_defaults(lewam_kernels_test)
lewam_gtest(lewam_kernels_test "kernels." "sanitize;arm64;tsan")
