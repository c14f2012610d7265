# lewam_fake_piper: simulated Piper arm controller (real protocol over any CanTransport) + lewam-fake-piper process.
add_library(lewam_fake_piper STATIC src/fake_piper.cpp src/fake_piper_process.cpp)
target_link_libraries(lewam_fake_piper PUBLIC lewam_hal_core)
lewam_target_defaults(lewam_fake_piper)

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/src/fake_piper_main.cpp)
  add_executable(lewam-fake-piper src/fake_piper_main.cpp)
  target_link_libraries(lewam-fake-piper PRIVATE lewam_fake_piper)
  lewam_target_defaults(lewam-fake-piper)
endif()
