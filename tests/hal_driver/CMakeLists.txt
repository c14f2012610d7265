# HAL driver tests (PiperArm, DualArm, limits, watchdog) against the simulated arm; no hardware, no AF_CAN needed.
# hal_driver_unit_test and hal_dual_arm_links_test link the production driver (lewam_hal) alone.
add_executable(hal_driver_unit_test test_limits_watchdog.cpp)
target_link_libraries(hal_driver_unit_test PRIVATE lewam_hal GTest::gtest_main)
lewam_target_defaults(hal_driver_unit_test)
lewam_gtest(hal_driver_unit_test "hal_driver." "sanitize;tsan;arm64")

add_executable(hal_dual_arm_links_test test_dual_arm_links.cpp)
target_link_libraries(hal_dual_arm_links_test PRIVATE lewam_hal GTest::gtest_main)
lewam_target_defaults(hal_dual_arm_links_test)
lewam_gtest(hal_dual_arm_links_test "hal_driver." "sanitize;tsan;arm64")

# PiperArm against an in-process FakePiperArm (sim_fixture.h), and DualArm's simulated back ends (lewam_hal_sim).
foreach(name piper_startup piper_fault piper_property piper_nonblocking dual_arm)
  set(t ${name}_test)  # target hal_<name>_test, source test_<name>.cpp
  add_executable(hal_${t} test_${name}.cpp)
  target_link_libraries(hal_${t} PRIVATE lewam_hal lewam_fake_piper GTest::gtest_main)
  lewam_target_defaults(hal_${t})
  add_dependencies(hal_${t} lewam-fake-piper)
  target_compile_definitions(hal_${t} PRIVATE LEWAM_FAKE_PIPER_PATH="$<TARGET_FILE:lewam-fake-piper>")
  lewam_gtest(hal_${t} "hal_driver." "sanitize;tsan")
endforeach()
target_link_libraries(hal_dual_arm_test PRIVATE lewam_hal_sim)
