# Test labels pick which presets run a test: "sanitize" (asan preset), "tsan" (tsan preset), "arm64" (qemu preset).
# Plain tests run in the release preset. Tests needing more than a few seconds belong in bench/soak targets instead.
include(GoogleTest)

# lewam_gtest(<target> <prefix> "<label;label>"): discover a GoogleTest binary's tests and give each the full label
# list. gtest_discover_tests(... PROPERTIES LABELS "a;b") keeps only the first label on CMake 3.25, so the labels are
# attached after discovery by a TEST_INCLUDE_FILES script that reads the generated <target>_TESTS list. Discovery runs
# before the tests (PRE_TEST), so cross builds list their tests under the emulator at ctest time, not at build time.
function(lewam_gtest target prefix labels)
  gtest_discover_tests(${target} TEST_PREFIX "${prefix}" DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60 ${ARGN})
  set(script ${CMAKE_CURRENT_BINARY_DIR}/${target}_labels.cmake)
  file(WRITE ${script}
       "if(DEFINED ${target}_TESTS)\n  set_tests_properties(\${${target}_TESTS} PROPERTIES LABELS \"${labels}\")\nendif()\n")
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${script})
endfunction()
foreach(dir format exporter kernels model reference parity hal hal_driver control hil arm64)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
