# The lewam CMake package as an outside project sees it (toolchain/cmake/LewamInstall.cmake). Label "install".
#   install.consumer     cmake --install this build into a temporary prefix, then configure, build and run
#                        consumer/ against that prefix alone: find_package(lewam CONFIG REQUIRED COMPONENTS ...),
#                        lewam::lewam (a Policy from the installed demo weights, one infer() on synthetic images),
#                        lewam::hal + lewam::hal_sim + lewam::control (simulated arms behind the safety layer); a
#                        consumer of lewam::lewam alone (no components) must build without the package finding
#                        OpenCV, Eigen or JSON; then a find_package asking for a component the package lacks must
#                        fail
#   install.package_deb  the host .deb (cpack into a temporary directory) holds the same package: every CLI, the
#                        libraries, the headers and the CMake config (tests/arm64/arm64_check.py deb)
# Both need the whole build first (every installed file). Not registered for cross or sanitizer builds.
if(CMAKE_CROSSCOMPILING OR LEWAM_SANITIZE)
  return()
endif()

add_test(NAME install.consumer
         COMMAND ${CMAKE_COMMAND} -DBUILD_DIR=${CMAKE_BINARY_DIR} -DWORK=${CMAKE_CURRENT_BINARY_DIR}/consumer
                 -DSOURCE=${CMAKE_CURRENT_SOURCE_DIR}/consumer -DGENERATOR=${CMAKE_GENERATOR}
                 -DCXX=${CMAKE_CXX_COMPILER} -DDATADIR=${CMAKE_INSTALL_DATADIR}
                 -DCMAKEDIR=${LEWAM_INSTALL_CMAKEDIR} -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
set_tests_properties(install.consumer PROPERTIES LABELS "install" TIMEOUT 600 RUN_SERIAL TRUE)

find_program(LEWAM_DEB_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/package_deb_args.cmake
     "set(BINS \"${LEWAM_CLI_TARGETS}\")\nset(FILES \"${LEWAM_PACKAGE_FILES}\")\n")
add_test(NAME install.package_deb
         COMMAND ${CMAKE_COMMAND} -DBUILD_DIR=${CMAKE_BINARY_DIR} -DOUT=${CMAKE_CURRENT_BINARY_DIR}/deb
                 -DCPACK=${CMAKE_CPACK_COMMAND} -DPYTHON=${LEWAM_DEB_PYTHON} -DARCH=${LEWAM_DEB_ARCH}
                 -DCHECK=${PROJECT_SOURCE_DIR}/tests/arm64/arm64_check.py
                 -DARGS=${CMAKE_CURRENT_BINARY_DIR}/package_deb_args.cmake
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/package_deb.cmake)
set_tests_properties(install.package_deb PROPERTIES LABELS "install" TIMEOUT 600)
