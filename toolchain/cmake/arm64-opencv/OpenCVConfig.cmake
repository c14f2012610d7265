# OpenCV package config for the arm64 sysroot (toolchain/install-cross.sh). Debian's libopencv-dev, which carries
# the real OpenCVConfig.cmake, depends on every OpenCV module; the sysroot holds only the modules the project uses
# (core, imgproc, imgcodecs, videoio), so this file describes those. Same variables and target names as upstream:
# OpenCV_FOUND, OpenCV_VERSION, OpenCV_INCLUDE_DIRS, OpenCV_LIBS (= requested modules, all if none requested),
# imported targets opencv_<module>.
set(_ocv_root "${CMAKE_SYSROOT}")
set(_ocv_libdir "${_ocv_root}/usr/lib/aarch64-linux-gnu")
set(OpenCV_INCLUDE_DIRS "${_ocv_root}/usr/include/opencv4")
file(STRINGS "${OpenCV_INCLUDE_DIRS}/opencv2/core/version.hpp" _ocv_ver REGEX "#define CV_VERSION_(MAJOR|MINOR|REVISION) ")
string(REGEX REPLACE ".*MAJOR +([0-9]+).*MINOR +([0-9]+).*REVISION +([0-9]+).*" "\\1.\\2.\\3" OpenCV_VERSION "${_ocv_ver}")
set(OpenCV_SHARED ON)

set(_ocv_all core imgproc imgcodecs videoio)
set(_ocv_want ${OpenCV_FIND_COMPONENTS})
if(NOT _ocv_want)
  set(_ocv_want ${_ocv_all})
endif()
set(OpenCV_FOUND TRUE)
foreach(_c IN LISTS _ocv_want)
  string(REPLACE "opencv_" "" _c "${_c}")
  set(_lib "${_ocv_libdir}/libopencv_${_c}.so")
  if(NOT EXISTS "${_lib}")
    set(OpenCV_${_c}_FOUND FALSE)
    if(OpenCV_FIND_REQUIRED_${_c})
      set(OpenCV_FOUND FALSE)
      set(OpenCV_NOT_FOUND_MESSAGE "OpenCV module '${_c}' is not in the arm64 sysroot (${_lib}); add libopencv-${_c}-dev to toolchain/install-cross.sh")
    endif()
    continue()
  endif()
  set(OpenCV_${_c}_FOUND TRUE)
  if(NOT TARGET opencv_${_c})
    add_library(opencv_${_c} SHARED IMPORTED)
    set_target_properties(opencv_${_c} PROPERTIES
      IMPORTED_LOCATION "${_lib}"
      INTERFACE_INCLUDE_DIRECTORIES "${OpenCV_INCLUDE_DIRS}")
  endif()
  list(APPEND OpenCV_LIBS opencv_${_c})
endforeach()
list(REMOVE_DUPLICATES OpenCV_LIBS)
set(OpenCV_LIBRARIES ${OpenCV_LIBS})
