# lewam-piper: bring-up CLI for one Piper arm (real SocketCAN interface or in-process simulated arm).
add_executable(lewam-piper lewam_piper.cpp)
target_link_libraries(lewam-piper PRIVATE lewam_hal lewam_fake_piper lewam_geometry)
lewam_target_defaults(lewam-piper)
if(LEWAM_STATIC_CLIS)
  target_link_options(lewam-piper PRIVATE -static)
endif()
install(TARGETS lewam-piper RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
