# The demo model the main job runs by default: the tiny synthetic architecture with seed 1, built (not committed).
set(LEWAM_DEMO_WEIGHTS ${LEWAM_SHARE_DIR}/demo.lwm)
add_custom_command(
  OUTPUT ${LEWAM_DEMO_WEIGHTS}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${LEWAM_SHARE_DIR}
  COMMAND lewam-export --synthetic tiny --seed 1 --quiet -o ${LEWAM_DEMO_WEIGHTS}
  DEPENDS lewam-export
  COMMENT "Exporting the tiny demo weights (synthetic, seed 1) to ${LEWAM_DEMO_WEIGHTS}"
  VERBATIM)
add_custom_target(demo-weights ALL DEPENDS ${LEWAM_DEMO_WEIGHTS})
install(FILES ${LEWAM_DEMO_WEIGHTS} DESTINATION ${CMAKE_INSTALL_DATADIR}/lewam)
