# lewam_image: PNG bytes → RGB (the lewam-infer image path), including the refusals.
add_executable(lewam_image_test test_image_io.cpp)
target_link_libraries(lewam_image_test PRIVATE lewam_image GTest::gtest_main)
lewam_target_defaults(lewam_image_test)
lewam_gtest(lewam_image_test "image." "sanitize")
