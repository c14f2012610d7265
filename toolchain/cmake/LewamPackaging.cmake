# Install layout, the flashable .deb (CPack, `cmake --build <dir> --target package`) and LEWAM_STATIC_CLIS.
# Included by the top CMakeLists after every component (and after LewamInstall.cmake), so every target of the tree
# exists here; every component is part of every build.
#
# Package layout (CPACK_PACKAGING_INSTALL_PREFIX /usr):
#   /usr/bin/lewam-{run,infer,export,bench,replay,piper,fake-piper}
#   /usr/lib/liblewam_*.a, /usr/include/lewam/..., /usr/lib/cmake/lewam/  the lewam CMake package (LewamInstall.cmake):
#                                                  find_package(lewam CONFIG) works against the installed package
#   /usr/share/lewam/demo.lwm                      (installed by weights/)
#   /usr/lib/systemd/system/lewam-run.service      (toolchain/packaging/; never enabled, Restart=no: see the unit)
#   /usr/share/lewam/lewam-run.default             copied to /etc/default/lewam-run by postinst if absent
#   /usr/share/lewam/lewam.limits.conf             copied to /etc/security/limits.d/lewam.conf by postinst if absent
#   /usr/share/doc/lewam/*.md, README.md
#   /usr/lib/python3/dist-packages/lewam/          the lewam Python package (runtime/python)
set(LEWAM_CLI_TARGETS lewam-run lewam-infer lewam-export lewam-bench lewam-replay lewam-piper lewam-fake-piper)
set(_lewam_pkg_dir ${PROJECT_SOURCE_DIR}/toolchain/packaging)

# --- LEWAM_STATIC_CLIS -----------------------------------------------------------------------------------------
# What "static" can mean with Debian 12's packages (checked for arm64 and amd64, see docs/install.md):
#  * CLIs that link neither OpenCV nor the model (lewam-export, lewam-piper, lewam-fake-piper): fully static
#    (-static, glibc included). They run on any aarch64 Linux with no library installed.
#  * CLIs that link OpenCV (lewam-infer: PNG; lewam-run: cameras, timing plot) or the model, whose GLES backend
#    links EGL / GLESv2 (PkgConfig:: targets; lewam-bench, lewam-replay too): Debian ships libopencv_*.a but not
#    static builds of their dependencies (GDAL, GDCM, FFmpeg, GStreamer, ...), and glvnd's libEGL / libGLESv2 only as
#    shared libraries (the driver is chosen at run time), so -static cannot link. These get -static-libstdc++
#    -static-libgcc: only glibc and the OpenCV / EGL runtime packages are needed on the controller.
# The decision is made here from each CLI's link closure, so CLI CMakeLists need not (and should not) add -static
# themselves; a -static they add to such a CLI is removed with a warning.
function(_lewam_link_closure_has_opencv tgt out_var)
  set(stack ${tgt})
  set(seen "")
  set(found FALSE)
  while(stack)
    list(POP_FRONT stack cur)
    if(cur IN_LIST seen)
      continue()
    endif()
    list(APPEND seen ${cur})
    if(cur MATCHES "^(opencv_|PkgConfig::)" OR (OpenCV_LIBS AND cur IN_LIST OpenCV_LIBS))
      set(found TRUE)
      break()
    endif()
    if(NOT TARGET ${cur})
      continue()
    endif()
    get_target_property(imported ${cur} IMPORTED)
    if(imported)
      continue()
    endif()
    set(deps "")
    foreach(prop LINK_LIBRARIES INTERFACE_LINK_LIBRARIES)
      get_target_property(v ${cur} ${prop})
      if(v)
        list(APPEND deps ${v})
      endif()
    endforeach()
    foreach(d IN LISTS deps)
      # $<LINK_ONLY:x>, $<TARGET_NAME_IF_EXISTS:x>, $<BUILD_INTERFACE:x> -> x
      string(REGEX REPLACE "^\\$<[A-Z_]+:([^>]+)>$" "\\1" d "${d}")
      if(NOT d MATCHES "[$<>]")
        list(APPEND stack ${d})
      endif()
    endforeach()
  endwhile()
  set(${out_var} ${found} PARENT_SCOPE)
endfunction()

set(LEWAM_STATIC_REPORT "")
if(LEWAM_STATIC_CLIS)
  foreach(cli IN LISTS LEWAM_CLI_TARGETS)
    _lewam_link_closure_has_opencv(${cli} uses_opencv)
    get_target_property(opts ${cli} LINK_OPTIONS)
    if(uses_opencv)
      if(opts AND "-static" IN_LIST opts)
        list(REMOVE_ITEM opts -static)
        set_property(TARGET ${cli} PROPERTY LINK_OPTIONS ${opts})
        message(WARNING "${cli}: links OpenCV or EGL/GLES, which Debian cannot link fully statically; -static "
                        "replaced by -static-libstdc++ -static-libgcc (LEWAM_STATIC_CLIS is handled in "
                        "LewamPackaging.cmake)")
      endif()
      target_link_options(${cli} PRIVATE -static-libstdc++ -static-libgcc)
      list(APPEND LEWAM_STATIC_REPORT "${cli}=static-libstdc++")
    else()
      if(NOT (opts AND "-static" IN_LIST opts))
        target_link_options(${cli} PRIVATE -static)
      endif()
      list(APPEND LEWAM_STATIC_REPORT "${cli}=static")
    endif()
  endforeach()
  message(STATUS "LEWAM_STATIC_CLIS: ${LEWAM_STATIC_REPORT}")
endif()

# --- install rules -----------------------------------------------------------------------------------------------
# (Some CLI folders also install their own target; installing the same file twice to the same place is harmless.)
foreach(cli IN LISTS LEWAM_CLI_TARGETS)
  install(TARGETS ${cli} RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endforeach()
install(FILES ${_lewam_pkg_dir}/lewam-run.service DESTINATION lib/systemd/system)
install(FILES ${_lewam_pkg_dir}/lewam-run.default ${_lewam_pkg_dir}/lewam.limits.conf
        DESTINATION ${CMAKE_INSTALL_DATADIR}/lewam)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/docs/ DESTINATION ${CMAKE_INSTALL_DOCDIR} FILES_MATCHING PATTERN "*.md")
install(FILES ${PROJECT_SOURCE_DIR}/README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})

# --- CPack: one .deb -------------------------------------------------------------------------------------------
if(CMAKE_CROSSCOMPILING AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(aarch64|arm64)$")
  set(LEWAM_DEB_ARCH arm64)
else()
  find_program(LEWAM_DPKG dpkg)
  if(LEWAM_DPKG)
    execute_process(COMMAND ${LEWAM_DPKG} --print-architecture OUTPUT_VARIABLE LEWAM_DEB_ARCH
                    OUTPUT_STRIP_TRAILING_WHITESPACE)
  else()
    set(LEWAM_DEB_ARCH amd64)
  endif()
endif()

# Runtime dependencies, written out (dpkg-shlibdeps cannot see into the cross sysroot). tests/arm64 checks that
# every DT_NEEDED library of every packaged binary is covered by one of these.
# Debian names the OpenCV runtime packages after the soname version, major*100+minor (4.6 -> libopencv-core406).
set(_ocv_abi 406)
if(OpenCV_VERSION MATCHES "^([0-9]+)\\.([0-9]+)")
  math(EXPR _ocv_abi "${CMAKE_MATCH_1} * 100 + ${CMAKE_MATCH_2}")
endif()
# The model's GLES backend links EGL and GLESv2 (glvnd: libegl1, libgles2; the GPU's driver or Mesa behind them).
set(LEWAM_DEB_DEPENDS "libc6 (>= 2.36), libstdc++6 (>= 12), libgcc-s1 (>= 3.0), adduser, libegl1, libgles2")
foreach(m core imgproc imgcodecs videoio)
  string(APPEND LEWAM_DEB_DEPENDS ", libopencv-${m}${_ocv_abi}")
endforeach()

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME lewam)
set(CPACK_PACKAGE_VENDOR "LeWAM onboard runtime")
set(CPACK_PACKAGE_CONTACT "LeWAM runtime maintainers <lewam@localhost>")
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "LeWAM policy runtime for two AgileX Piper arms (30 Hz, SocketCAN)")
set(CPACK_PACKAGE_DESCRIPTION
    "Exporter, zero-allocation inference runtime, Piper CAN driver with simulated arm, and the 30 Hz control loop\n with watchdogs (lewam-run), plus tiny demo weights and a systemd unit for one operator-started rollout.")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_STRIP_FILES ON)
set(CPACK_DEBIAN_PACKAGE_ARCHITECTURE ${LEWAM_DEB_ARCH})
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # lewam_<version>_<arch>.deb
set(CPACK_DEBIAN_PACKAGE_SECTION misc)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "${LEWAM_DEB_DEPENDS}")
# The -dev packages are what find_package(lewam) needs to build a program against the installed CMake package.
set(CPACK_DEBIAN_PACKAGE_SUGGESTS "can-utils, v4l-utils, cmake, g++, pkg-config, libeigen3-dev, nlohmann-json3-dev, ")
string(APPEND CPACK_DEBIAN_PACKAGE_SUGGESTS "libopencv-dev, libegl-dev, libgles-dev")
# The lewam Python package (/usr/lib/python3/dist-packages/lewam) runs on Debian's python3 and
# NumPy; the robot program itself needs neither, so they are recommended, not required.
if(TARGET _lewam)
  set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "python3 (>= 3.11), python3 (<< 3.12), python3-numpy")
endif()
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS OFF)
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${_lewam_pkg_dir}/postinst ${_lewam_pkg_dir}/prerm ${_lewam_pkg_dir}/postrm)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
set(CPACK_OUTPUT_FILE_PREFIX ${CMAKE_BINARY_DIR}/package)
set(LEWAM_DEB_FILE ${CPACK_OUTPUT_FILE_PREFIX}/lewam_${PROJECT_VERSION}_${LEWAM_DEB_ARCH}.deb)
include(CPack)
