# hal/: transports + codec + simulated arm (core, sim), arm driver + dual arm (driver), CLIs (tools).
foreach(dir core sim driver tools)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
