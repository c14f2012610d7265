# hal/, in dependency order: core (CAN frames, transports, Piper codec), driver (PiperArm, DualArm on SocketCAN or
# on given transports: lewam_hal, no simulator), sim (the simulated arm, lewam-fake-piper, and lewam_hal_sim: DualArm
# with simulated arms), tools (lewam-piper).
add_subdirectory(core)
add_subdirectory(driver)
add_subdirectory(sim)
add_subdirectory(tools)
