# Helpers shared by the tests. lewam_test_alloc_counter (alloc_counter.h): the counting global allocation functions
# behind the "allocates nothing" checks; a test executable that links it has them instead of the C++ runtime's.
add_library(lewam_test_alloc_counter STATIC alloc_counter.cpp)
target_include_directories(lewam_test_alloc_counter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
lewam_target_defaults(lewam_test_alloc_counter)

# The counter itself: what it sees and what it does not (this thread, all threads, every allocation form).
if(NOT LEWAM_SANITIZE)
  add_executable(test_alloc_counter test_alloc_counter.cpp)
  target_link_libraries(test_alloc_counter PRIVATE lewam_test_alloc_counter GTest::gtest_main Threads::Threads)
  lewam_target_defaults(test_alloc_counter)
  lewam_gtest(test_alloc_counter "common." "arm64")
endif()
