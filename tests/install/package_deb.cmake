# install.package_deb (tests/install/CMakeLists.txt): the host .deb, made by cpack into OUT, holds every CLI and the
# lewam CMake package (FILES: libraries, headers, config, relative to /usr). cmake -DBUILD_DIR= -DOUT= -DCPACK=
# -DPYTHON= -DARCH= -DCHECK= -DARGS= -P package_deb.cmake
include(${ARGS})  # BINS, FILES
file(REMOVE_RECURSE ${OUT})
execute_process(COMMAND ${CPACK} --config ${BUILD_DIR}/CPackConfig.cmake -B ${OUT}
                        -D CPACK_OUTPUT_FILE_PREFIX=${OUT}
                RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
message("${out}")
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "install.package_deb: cpack failed (exit ${rc})")
endif()
execute_process(COMMAND ${PYTHON} ${CHECK} deb --dir ${OUT} --arch ${ARCH} --bins ${BINS} --files ${FILES}
                RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "install.package_deb: the package check failed (exit ${rc})")
endif()
