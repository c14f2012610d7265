# lewam-replay: re-runs a flight recording (lewam-run --record DIR) and compares every chunk.
add_executable(lewam-replay main.cpp)
target_link_libraries(lewam-replay PRIVATE lewam_control lewam_control_plot lewam_model)
if(LEWAM_STATIC_CLIS)
  target_link_options(lewam-replay PRIVATE -static-libstdc++ -static-libgcc)
endif()
lewam_target_defaults(lewam-replay)
install(TARGETS lewam-replay RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
