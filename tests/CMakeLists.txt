# Test labels pick which presets run a test: "sanitize" (asan preset), "tsan" (tsan preset), "arm64" (qemu preset).
# Plain tests run in the release preset. Tests needing more than a few seconds belong in bench/soak targets instead.
include(GoogleTest)
foreach(dir format exporter kernels model reference parity hal hal_driver control hil arm64)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
