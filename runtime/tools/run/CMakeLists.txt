# lewam-run: the robot program (runtime/tools/run/main.cpp): the model runtime (Policy::create), the control loop, and
# the arms through lewam_hal_sim (SocketCAN, or simulated arms: --robot sim spawns lewam-fake-piper from the same bin/
# directory). The no-argument run loads share/lewam/demo.lwm.
add_executable(lewam-run main.cpp)
target_link_libraries(lewam-run PRIVATE lewam_control lewam_control_testing lewam_control_plot lewam_model lewam_hal_sim)
add_dependencies(lewam-run lewam-fake-piper demo-weights)
if(LEWAM_STATIC_CLIS)
  target_link_options(lewam-run PRIVATE -static-libstdc++ -static-libgcc)
endif()
lewam_target_defaults(lewam-run)
install(TARGETS lewam-run RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
