# lewam_hal: Piper arm driver (PiperArm), dual-arm system (DualArm), limits, watchdog. The production driver: on
# lewam_hal_core only, no simulator (the simulated back ends are lewam_hal_sim, hal/sim).
add_library(lewam_hal STATIC
  src/arm_system.cpp
  src/arm_limits.cpp
  src/watchdog.cpp
  src/piper_arm.cpp
  src/dual_arm.cpp
)
target_include_directories(lewam_hal PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_hal PUBLIC lewam_hal_core lewam_common Threads::Threads)
lewam_target_defaults(lewam_hal)
