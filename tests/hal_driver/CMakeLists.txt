# HAL driver tests (PiperArm, DualArm, limits, watchdog) against the simulated arm; no hardware, no AF_CAN needed.
if(NOT TARGET lewam_hal OR NOT TARGET lewam_fake_piper)
  return()
endif()

add_executable(hal_driver_unit_test limits_watchdog_test.cpp)
target_link_libraries(hal_driver_unit_test PRIVATE lewam_hal GTest::gtest_main)
lewam_target_defaults(hal_driver_unit_test)
lewam_gtest(hal_driver_unit_test "hal_driver." "sanitize;tsan;arm64")

set(_lewam_hal_sim_tests
  piper_startup_test
  piper_fault_test
  piper_property_test
  piper_nonblocking_test
  dual_arm_test
)
foreach(t ${_lewam_hal_sim_tests})
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${t}.cpp)
    continue()
  endif()
  add_executable(hal_${t} ${t}.cpp)
  target_link_libraries(hal_${t} PRIVATE lewam_hal GTest::gtest_main)
  lewam_target_defaults(hal_${t})
  if(TARGET lewam-fake-piper)
    add_dependencies(hal_${t} lewam-fake-piper)
    target_compile_definitions(hal_${t} PRIVATE LEWAM_FAKE_PIPER_PATH="$<TARGET_FILE:lewam-fake-piper>")
  endif()
  lewam_gtest(hal_${t} "hal_driver." "sanitize;tsan")
endforeach()
