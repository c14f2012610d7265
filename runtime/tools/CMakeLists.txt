# One folder per CLI: infer (lewam-infer), bench (lewam-bench), run (lewam-run).
foreach(dir infer bench run)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
