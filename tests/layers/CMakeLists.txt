# The layer check itself (toolchain/cmake/LewamLayers.cmake, run on this tree at the end of every configure), on a
# fixture project with two layers (fixture/): the right direction passes; a lower layer linking a higher one (through
# an ALIAS) fails the configure naming both; a library linking an application's target fails too.
set(fixture ${CMAKE_CURRENT_SOURCE_DIR}/fixture)
foreach(case ok violation app_target)
  add_test(NAME layers.${case}
           COMMAND ${CMAKE_COMMAND} -S ${fixture} -B ${CMAKE_CURRENT_BINARY_DIR}/${case} -DCASE=${case}
                   -DLEWAM_MODULES=${PROJECT_SOURCE_DIR}/toolchain/cmake)
  set_tests_properties(layers.${case} PROPERTIES LABELS "layers" TIMEOUT 60)
endforeach()
set_tests_properties(layers.ok PROPERTIES PASS_REGULAR_EXPRESSION
  "Layer check: 3 libraries, every link points to a lower layer")
set_tests_properties(layers.violation PROPERTIES PASS_REGULAR_EXPRESSION
  "low_lib \\(low, layer 0\\) links high_lib \\(high, layer 1\\): a library may only link libraries of lower layers")
set_tests_properties(layers.app_target PROPERTIES PASS_REGULAR_EXPRESSION
  "low_lib \\(low, layer 0\\) links app_lib \\(app\\), which is no library layer")
