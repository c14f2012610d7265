# lewam_hal_core: CAN frame type, transports (SocketCAN, SOCK_SEQPACKET, memory) and the Piper codec. Each hal
# library exports only its own include/ (core, driver, sim), so a program on the production driver cannot include a
# simulator header.
add_library(lewam_hal_core STATIC
  src/can_frame.cpp
  src/link_events.cpp
  src/sim_link.cpp
  src/memory_transport.cpp
  src/seqpacket_transport.cpp
  src/socketcan_transport.cpp
  src/piper_codec.cpp
  src/can_link_info.cpp
)
target_include_directories(lewam_hal_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_hal_core PUBLIC lewam_common Threads::Threads)
lewam_target_defaults(lewam_hal_core)
