# HIL timing tests: the control runtime against two simulated Piper arms in separate processes over socketpairs
# (DualArm sim_process + lewam-fake-piper). Timing-sensitive, so RUN_SERIAL and not in the sanitizer presets.
add_executable(test_hil test_hil.cpp)
target_link_libraries(test_hil PRIVATE lewam_control lewam_hal_sim GTest::gtest_main)
target_compile_definitions(test_hil PRIVATE LEWAM_FAKE_PIPER_PATH="$<TARGET_FILE:lewam-fake-piper>")
add_dependencies(test_hil lewam-fake-piper)
lewam_target_defaults(test_hil)
lewam_gtest(test_hil "hil." "hil" PROPERTIES RUN_SERIAL TRUE TIMEOUT 60)

add_executable(test_hil_sigterm test_hil_sigterm.cpp)
target_link_libraries(test_hil_sigterm PRIVATE lewam_control lewam_hal_sim GTest::gtest_main)
target_compile_definitions(test_hil_sigterm PRIVATE LEWAM_RUN_PATH="$<TARGET_FILE:lewam-run>"
  LEWAM_FAKE_PIPER_PATH="$<TARGET_FILE:lewam-fake-piper>")
add_dependencies(test_hil_sigterm lewam-run lewam-fake-piper)
lewam_target_defaults(test_hil_sigterm)
lewam_gtest(test_hil_sigterm "hil." "hil" PROPERTIES RUN_SERIAL TRUE TIMEOUT 60)

# Soak (not in ctest): the full-size synthetic model for 10 minutes through lewam-run, same figures as the HIL
# tests. Needs lewam-export (synthetic full-size weights) and the model runtime.
set(LEWAM_SOAK_SECONDS 600 CACHE STRING "Duration of the soak target's rollout")
set(_soak_weights ${CMAKE_BINARY_DIR}/soak/full-bf16.lwm)
add_custom_target(soak
  COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_BINARY_DIR}/soak
  COMMAND sh -c "test -f '${_soak_weights}' || '${CMAKE_RUNTIME_OUTPUT_DIRECTORY}/lewam-export' --synthetic full --dtype bf16 --seed 1 -o '${_soak_weights}'"
  # Default flags (schedule auto: on a small machine the full model's latency exceeds the async budget and the
  # rollout runs sync, the arms moving between inferences); only the 3-minute rollout cap is lifted.
  COMMAND ${CMAKE_RUNTIME_OUTPUT_DIRECTORY}/lewam-run --weights ${_soak_weights} --robot sim --duration ${LEWAM_SOAK_SECONDS}
          --rollout-cap 3600 --telemetry ${CMAKE_BINARY_DIR}/soak/telemetry
  DEPENDS lewam-run
  USES_TERMINAL
  VERBATIM
  COMMENT "soak: full-size synthetic model, ${LEWAM_SOAK_SECONDS} s rollout on two simulated arms")
add_dependencies(soak lewam-export)
