# lewam_fake_piper: simulated Piper arm controller (real protocol over any CanTransport) and FakePiperProcess (spawns
# the lewam-fake-piper process, built here too). On lewam_hal_core only.
add_library(lewam_fake_piper STATIC src/fake_piper.cpp src/fake_piper_process.cpp)
target_include_directories(lewam_fake_piper PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_fake_piper PUBLIC lewam_hal_core)
lewam_target_defaults(lewam_fake_piper)

add_executable(lewam-fake-piper src/fake_piper_main.cpp)
target_link_libraries(lewam-fake-piper PRIVATE lewam_fake_piper)
lewam_target_defaults(lewam-fake-piper)

# lewam_hal_sim: the dual arm with a back end chosen at run time, simulated ones included (lewam/hal/sim_dual_arm.h):
# the driver (lewam_hal) on the simulators' transports. Programs using sim_process also need lewam-fake-piper.
add_library(lewam_hal_sim STATIC src/sim_dual_arm.cpp)
target_include_directories(lewam_hal_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_hal_sim PUBLIC lewam_hal lewam_fake_piper)
lewam_target_defaults(lewam_hal_sim)
