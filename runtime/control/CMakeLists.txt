# lewam_control: the 30 Hz control loop, asynchronous chunked inference, safety layer, watchdogs, cameras,
# telemetry, flight recorder. Works on the Policy / ArmSystem interfaces (a FakePolicy, a FakeArmSystem or the real
# ones); it links the libraries that define them (lewam_model, lewam_hal), the layers below it.
# Two libraries beside it keep what a robot program does not need out of it, each with its own include folder:
#   lewam_control_testing  the stand-ins FakeArmSystem and BringUpPolicy (tests, lewam-run --robot fake /
#                          --policy bringup)
#   lewam_control_plot     timing.png (write_timing_plot) and the monitor map (write_monitor_map), linked by the
#                          tools that draw them
add_library(lewam_control STATIC
  src/realtime.cpp
  src/doorbell.cpp
  src/safety.cpp
  src/watchdog.cpp
  src/schedule.cpp
  src/camera.cpp
  src/telemetry.cpp
  src/inference_worker.cpp
  src/control_loop.cpp
  src/rollout.cpp
  src/recorder.cpp
  src/monitor.cpp
)
target_include_directories(lewam_control PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(lewam_control SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(lewam_control PUBLIC lewam_model lewam_hal lewam_geometry lewam_format lewam_common
  Threads::Threads ${OpenCV_LIBS})
lewam_target_defaults(lewam_control)

add_library(lewam_control_testing STATIC testing/src/fake_arm_system.cpp testing/src/bringup_policy.cpp)
target_include_directories(lewam_control_testing PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/testing/include)
target_link_libraries(lewam_control_testing PUBLIC lewam_control)
lewam_target_defaults(lewam_control_testing)

add_library(lewam_control_plot STATIC plot/src/timing_plot.cpp plot/src/monitor_map.cpp)
target_include_directories(lewam_control_plot PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/plot/include)
target_include_directories(lewam_control_plot SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(lewam_control_plot PUBLIC lewam_control PRIVATE ${OpenCV_LIBS})
lewam_target_defaults(lewam_control_plot)
# The flight recorder's manifest names the build: git describe at configure time (re-run cmake to refresh it).
execute_process(COMMAND git describe --always --dirty --tags WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
                OUTPUT_VARIABLE LEWAM_GIT_DESCRIBE OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
if(NOT LEWAM_GIT_DESCRIBE)
  set(LEWAM_GIT_DESCRIBE "no-git")
endif()
set_source_files_properties(src/recorder.cpp PROPERTIES
  COMPILE_DEFINITIONS "LEWAM_BUILD_VERSION=\"${PROJECT_VERSION}-${LEWAM_GIT_DESCRIBE}\"")
