# lewam_hal: Piper arm driver (PiperArm), dual-arm system (DualArm), limits, watchdog.
set(_lewam_hal_sources
  src/arm_system.cpp
  src/arm_limits.cpp
  src/watchdog.cpp
  src/piper_arm.cpp
  src/dual_arm.cpp
)
set(_lewam_hal_existing)
foreach(src ${_lewam_hal_sources})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${src})
    list(APPEND _lewam_hal_existing ${src})
  endif()
endforeach()
add_library(lewam_hal STATIC ${_lewam_hal_existing})
target_include_directories(lewam_hal PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/../include)
target_link_libraries(lewam_hal PUBLIC lewam_common Threads::Threads)
if(TARGET lewam_hal_core)
  target_link_libraries(lewam_hal PUBLIC lewam_hal_core)
endif()
if(TARGET lewam_fake_piper)
  target_link_libraries(lewam_hal PUBLIC lewam_fake_piper)
endif()
lewam_target_defaults(lewam_hal)
