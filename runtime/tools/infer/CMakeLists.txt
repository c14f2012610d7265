# lewam-infer: one inference from three PNGs, actions as JSON (--dump-stages: the stage tensors for the parity tests).
add_executable(lewam-infer main.cpp)
target_link_libraries(lewam-infer PRIVATE lewam_model lewam_image nlohmann_json::nlohmann_json)
lewam_target_defaults(lewam-infer)
install(TARGETS lewam-infer RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
