# Checks of the aarch64 cross build that belong to no other part (tests/arm64/arm64_check.py does the work).
#
# Host build (any non-cross preset; runs in the release preset):
#   arm64ref.host_reference    fixed PNGs + noise, the host lewam-infer's actions for the demo model, determinism
#                              and 1-vs-2-thread agreement -> ${CMAKE_BINARY_DIR}/arm64-ref/        (no label)
# aarch64 cross build (label arm64, run under qemu-aarch64 by ctest --preset aarch64):
#   arm64.infer_host_weights   arm64 lewam-infer, host-exported demo.lwm   vs host actions (parity tolerance)
#   arm64.infer_arm64_weights  arm64 lewam-infer, arm64-exported demo.lwm  vs host actions (exporter + runtime)
#   arm64.bench                arm64 lewam-bench on the tiny demo model: runs, prints its (emulated) figures,
#                              and, once lewam-bench has --actions-out, matches the host's actions
#   arm64.package_deb          the arm64 .deb (cmake --build --target package first): metadata, files (CLIs, the
#                              Python package, libraries, headers, CMake package), ELF machine, DT_NEEDED vs Depends
# The host reference folder is LEWAM_HOST_REFERENCE_DIR (default: the release preset's build/release/arm64-ref);
# without it the arm64 tests FAIL (they do not skip). Emulated timings are not performance numbers.
find_program(LEWAM_HOST_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH
             DOC "host python3 for the arm64 checks (standard library only)")
if(NOT LEWAM_HOST_PYTHON)
  message(WARNING "tests/arm64: /usr/bin/python3 not found; arm64 checks not registered")
  return()
endif()
set(check ${CMAKE_CURRENT_SOURCE_DIR}/arm64_check.py)
set(demo ${LEWAM_SHARE_DIR}/demo.lwm)

if(NOT CMAKE_CROSSCOMPILING)
  add_test(NAME arm64ref.host_reference
           COMMAND ${LEWAM_HOST_PYTHON} ${check} host-reference --infer $<TARGET_FILE:lewam-infer>
                   --bench $<TARGET_FILE:lewam-bench> --weights ${demo} --out ${CMAKE_BINARY_DIR}/arm64-ref)
  set_tests_properties(arm64ref.host_reference PROPERTIES TIMEOUT 120)
  return()
endif()

set(LEWAM_HOST_REFERENCE_DIR ${PROJECT_SOURCE_DIR}/build/release/arm64-ref CACHE PATH
    "arm64ref.host_reference output of the host build, compared against by the arm64 tests")
list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " emu)
set(ref ${LEWAM_HOST_REFERENCE_DIR})

add_test(NAME arm64.infer_host_weights
         COMMAND ${LEWAM_HOST_PYTHON} ${check} infer --ref ${ref} --infer $<TARGET_FILE:lewam-infer>
                 --emulator ${emu} --what "lewam-infer, arm64 vs host, host-exported weights")
set_tests_properties(arm64.infer_host_weights PROPERTIES LABELS "arm64" TIMEOUT 300)
add_test(NAME arm64.infer_arm64_weights
         COMMAND ${LEWAM_HOST_PYTHON} ${check} infer --ref ${ref} --infer $<TARGET_FILE:lewam-infer>
                 --weights ${demo} --emulator ${emu} --what "lewam-infer, arm64 vs host, arm64-exported weights")
set_tests_properties(arm64.infer_arm64_weights PROPERTIES LABELS "arm64" TIMEOUT 300)

add_test(NAME arm64.bench
         COMMAND ${LEWAM_HOST_PYTHON} ${check} bench --ref ${ref} --bench $<TARGET_FILE:lewam-bench>
                 --emulator ${emu})
set_tests_properties(arm64.bench PROPERTIES LABELS "arm64" TIMEOUT 300)

# The package is built by `cmake --build <dir> --target package` (cpack) before ctest: every CLI, the static
# libraries, the headers and the CMake package config must be in it (LewamPackaging.cmake, LewamInstall.cmake).
add_test(NAME arm64.package_deb
         COMMAND ${LEWAM_HOST_PYTHON} ${check} deb --dir ${CMAKE_BINARY_DIR}/package --arch arm64
                 --bins ${LEWAM_CLI_TARGETS} --files ${LEWAM_PACKAGE_FILES}
                 --python-module $<$<TARGET_EXISTS:_lewam>:$<TARGET_FILE_NAME:_lewam>>)
set_tests_properties(arm64.package_deb PROPERTIES LABELS "arm64" TIMEOUT 60)
