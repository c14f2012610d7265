# HAL core + simulated arm tests. Labels: sanitize (all), tsan (threaded), arm64 (pure codec/transport).
add_executable(hal_codec_test test_codec.cpp)
target_link_libraries(hal_codec_test PRIVATE lewam_hal_core GTest::gtest_main)
lewam_target_defaults(hal_codec_test)
lewam_gtest(hal_codec_test "hal." "sanitize;arm64")

add_executable(hal_transport_test test_transport.cpp)
target_link_libraries(hal_transport_test PRIVATE lewam_hal_core GTest::gtest_main)
lewam_target_defaults(hal_transport_test)
lewam_gtest(hal_transport_test "hal." "sanitize;tsan;arm64")

# Links the allocation counter (tests/common: it replaces the global allocation functions), so it is its own
# executable; not built under sanitizers (their runtimes own the allocator).
if(NOT LEWAM_SANITIZE)
  add_executable(hal_alloc_test test_alloc.cpp)
  target_link_libraries(hal_alloc_test PRIVATE lewam_hal_core lewam_test_alloc_counter GTest::gtest_main)
  lewam_target_defaults(hal_alloc_test)
  lewam_gtest(hal_alloc_test "hal." "arm64")
endif()

add_executable(hal_fake_piper_test test_fake_piper.cpp)
target_link_libraries(hal_fake_piper_test PRIVATE lewam_fake_piper GTest::gtest_main)
lewam_target_defaults(hal_fake_piper_test)
lewam_gtest(hal_fake_piper_test "hal." "sanitize;tsan")

add_executable(hal_fake_piper_process_test test_fake_piper_process.cpp)
target_link_libraries(hal_fake_piper_process_test PRIVATE lewam_fake_piper GTest::gtest_main)
target_compile_definitions(hal_fake_piper_process_test PRIVATE LEWAM_FAKE_PIPER_EXE="$<TARGET_FILE:lewam-fake-piper>")
add_dependencies(hal_fake_piper_process_test lewam-fake-piper)
lewam_target_defaults(hal_fake_piper_process_test)
lewam_gtest(hal_fake_piper_process_test "hal." "sanitize;tsan")

# lewam-piper's numbers are strict: --speed 4294967297 must not wrap to 1 %, --seconds inf|abc must not run.
foreach(c "speed_wrap|--speed|4294967297|--speed: expected an integer in \\[1, 100\\], got '4294967297'"
          "seconds_inf|--seconds|inf|--seconds: expected a number in \\[0.1, 86400\\], got 'inf'"
          "seconds_abc|--seconds|abc|--seconds: expected a number in \\[0.1, 86400\\], got 'abc'")
  string(REPLACE "|" ";" parts "${c}")
  list(GET parts 0 name)
  list(GET parts 1 flag)
  list(GET parts 2 value)
  list(GET parts 3 want)
  add_test(NAME hal.piper_cli_${name} COMMAND lewam-piper --sim monitor ${flag} ${value})
  set_tests_properties(hal.piper_cli_${name} PROPERTIES PASS_REGULAR_EXPRESSION "${want}" LABELS "sanitize")
endforeach()
