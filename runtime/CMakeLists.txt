# runtime/: format (shared with the exporter), kernels, model, control loop, CLIs.
foreach(dir common format kernels model control tools)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
