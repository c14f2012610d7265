# Unit tests of the control runtime (lewam_control): primitives, delay compensation, safety, watchdogs (fake
# clock), scheduling rules and RTC targets, rollouts with a FakePolicy and an in-process FakeArmSystem (async, sync,
# auto, RTC), RTC with the real tiny model (also under injected latency outliers), telemetry write failures, and the
# loop's zero-allocation check. The stand-ins come from lewam_control_testing.

function(lewam_control_test name labels)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE lewam_control lewam_control_testing GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  lewam_target_defaults(${name})
  if(LEWAM_CONTROL_TEST_PROPS)
    lewam_gtest(${name} "control." "${labels}" PROPERTIES ${LEWAM_CONTROL_TEST_PROPS})
  else()
    lewam_gtest(${name} "control." "${labels}")
  endif()
endfunction()

lewam_control_test(test_control_primitives "control;sanitize;tsan" test_primitives.cpp)
lewam_control_test(test_control_schedule "control;sanitize" test_chunk_schedule.cpp)
lewam_control_test(test_control_safety "control;sanitize" test_safety.cpp)
lewam_control_test(test_control_watchdog "control;sanitize" test_watchdog.cpp)
lewam_control_test(test_control_schedule_rules "control;sanitize" test_schedule.cpp)
# test_control_alloc links the allocation counter (tests/common): plain builds only (the sanitizers bring their own
# allocator).
# Reaction-time bounds of tens of ms: keep other tests off the CPUs meanwhile.
set(LEWAM_CONTROL_TEST_PROPS RUN_SERIAL TRUE)
lewam_control_test(test_control_rollout "control;sanitize;tsan" test_rollout.cpp)
lewam_control_test(test_control_safety_geometry "control;sanitize" test_safety_geometry.cpp)
lewam_control_test(test_control_sync "control;sanitize;tsan" test_sync_rollout.cpp)
# Telemetry files with failing writes (links to /dev/full): CSVs, the plot, summary.txt, the rollout's report.
lewam_control_test(test_control_telemetry "control;sanitize" test_telemetry.cpp)
target_link_libraries(test_control_telemetry PRIVATE lewam_control_plot)
# RTC guidance with the real tiny model (exported in-process): guided prefix vs committed actions, boundary jumps.
lewam_control_test(test_control_rtc_model "control" test_rtc_model.cpp)
target_link_libraries(test_control_rtc_model PRIVATE lewam_model lewam_exporter)
if(NOT LEWAM_SANITIZE)
  lewam_control_test(test_control_alloc "control" test_loop_alloc.cpp)
  target_link_libraries(test_control_alloc PRIVATE lewam_test_alloc_counter)
endif()
set(LEWAM_CONTROL_TEST_PROPS)
# Flight recorder (recorder.h): round trip, refusals, a full ring, draw_noise; then lewam-run --record +
# lewam-replay end to end with the demo model (bit-identical, SIGKILL, refusals).
set(LEWAM_CONTROL_TEST_PROPS RUN_SERIAL TRUE)
lewam_control_test(test_control_recorder "control" test_recorder.cpp)
set(LEWAM_CONTROL_TEST_PROPS)
target_link_libraries(test_control_recorder PRIVATE lewam_model)
target_compile_definitions(test_control_recorder PRIVATE LEWAM_DEMO_LWM="${CMAKE_BINARY_DIR}/share/lewam/demo.lwm")
add_dependencies(test_control_recorder demo-weights)
add_test(NAME control.recorder_cli
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_recorder_cli.sh $<TARGET_FILE:lewam-run> $<TARGET_FILE:lewam-replay>
                 ${CMAKE_BINARY_DIR}/share/lewam/demo.lwm $<TARGET_FILE:lewam-export>
                 ${CMAKE_CURRENT_BINARY_DIR}/recorder_cli_work)
set_tests_properties(control.recorder_cli PROPERTIES LABELS "control" RUN_SERIAL TRUE TIMEOUT 180)
# World-model monitor (offset, score vs references, conformal threshold and its file, calibration, recorder
# version 3) and chunk screening, with rollouts of a FakePolicy with synthetic features. Not labelled tsan: the
# monitor map's PNG goes through OpenCV, where TSan reports a lock-order inversion inside libgdal (its own mutexes);
# under TSan the test's own threads report nothing.
set(LEWAM_CONTROL_TEST_PROPS RUN_SERIAL TRUE)
lewam_control_test(test_control_monitor "control;sanitize" test_monitor.cpp)
set(LEWAM_CONTROL_TEST_PROPS)
target_link_libraries(test_control_monitor PRIVATE lewam_control_plot)
# Camera sources that must not hang (FIFOs in an image folder) or abort (an index beyond int).
lewam_control_test(test_control_camera "control" test_camera.cpp)
# lewam-run / lewam-replay / lewam-infer: command-line and start-up refusals (never a hang, a crash, a silent default).
add_test(NAME control.run_cli
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_run_cli.sh $<TARGET_FILE:lewam-run> $<TARGET_FILE:lewam-replay>
                 $<TARGET_FILE:lewam-infer> ${CMAKE_BINARY_DIR}/share/lewam/demo.lwm
                 ${CMAKE_CURRENT_BINARY_DIR}/run_cli_work)
set_tests_properties(control.run_cli PROPERTIES LABELS "control" RUN_SERIAL TRUE TIMEOUT 300)
