# The lewam CMake package. Included by the top-level CMakeLists after every component, so every library exists:
#
#   lewam::<name>   every library of the layer directories (LewamLayers.cmake), named without its lewam_ prefix:
#                   lewam::common, format, geometry, kernels, model, image, exporter, hal_core, hal, fake_piper,
#                   hal_sim, control. The same names work inside this build (ALIAS targets) and after
#                   find_package(lewam CONFIG REQUIRED) (imported targets of lewamTargets.cmake).
#   lewam::lewam    what a program needs to lewam::Policy::create() a .lwm file and infer(): the model runtime
#                   (lewam_runtime here: an INTERFACE library on lewam_model, lewam_format, lewam_kernels,
#                   lewam_common).
#
# Installed (cmake --install <build> [--prefix P]; the .deb ships the same files under /usr):
#   lib/liblewam_*.a                                   the static libraries
#   include/lewam/...                                  the public headers (every include/ directory of a library)
#   lib/cmake/lewam/lewam{Config,ConfigVersion,Targets,Targets-<config>}.cmake
#
# Include directories: a library names its source-tree include/ directories as usual; here every absolute include
# directory of a packaged library is wrapped in $<BUILD_INTERFACE:...> and $<INSTALL_INTERFACE:include> is added,
# so installed targets point into the prefix (third-party include paths come with their own imported targets).
include(CMakePackageConfigHelpers)
include(LewamLayers)

set(LEWAM_INSTALL_CMAKEDIR ${CMAKE_INSTALL_LIBDIR}/cmake/lewam)

lewam_library_targets(_lewam_pkg_libs)
set(_lewam_pkg_include_dirs "")
foreach(_t IN LISTS _lewam_pkg_libs)
  string(REGEX REPLACE "^lewam_" "" _name ${_t})
  add_library(lewam::${_name} ALIAS ${_t})
  set_target_properties(${_t} PROPERTIES EXPORT_NAME ${_name})
  foreach(_prop INTERFACE_INCLUDE_DIRECTORIES INTERFACE_SYSTEM_INCLUDE_DIRECTORIES)
    get_target_property(_dirs ${_t} ${_prop})
    if(NOT _dirs)
      continue()
    endif()
    set(_new "")
    foreach(_d IN LISTS _dirs)
      if(IS_ABSOLUTE "${_d}")
        list(APPEND _new "$<BUILD_INTERFACE:${_d}>")
        cmake_path(IS_PREFIX PROJECT_SOURCE_DIR "${_d}" NORMALIZE _in_tree)
        if(_in_tree)
          list(APPEND _lewam_pkg_include_dirs "${_d}")
        endif()
      else()
        list(APPEND _new "${_d}")
      endif()
    endforeach()
    if(_prop STREQUAL "INTERFACE_INCLUDE_DIRECTORIES")
      list(APPEND _new "$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>")
    endif()
    set_property(TARGET ${_t} PROPERTY ${_prop} "${_new}")
  endforeach()
endforeach()
list(REMOVE_DUPLICATES _lewam_pkg_include_dirs)

add_library(lewam_runtime INTERFACE)
target_link_libraries(lewam_runtime INTERFACE lewam_model lewam_format lewam_kernels lewam_common)
set_target_properties(lewam_runtime PROPERTIES EXPORT_NAME lewam)
add_library(lewam::lewam ALIAS lewam_runtime)
set(LEWAM_PACKAGE_COMPONENTS "")
foreach(_t IN LISTS _lewam_pkg_libs ITEMS lewam_runtime)
  get_target_property(_name ${_t} EXPORT_NAME)
  list(APPEND LEWAM_PACKAGE_COMPONENTS ${_name})
endforeach()
list(JOIN LEWAM_PACKAGE_COMPONENTS ", " LEWAM_PACKAGE_COMPONENTS)

install(TARGETS ${_lewam_pkg_libs} lewam_runtime EXPORT lewamTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
foreach(_d IN LISTS _lewam_pkg_include_dirs)
  install(DIRECTORY ${_d}/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} FILES_MATCHING PATTERN "*.h" PATTERN "*.hpp")
endforeach()
install(EXPORT lewamTargets NAMESPACE lewam:: DESTINATION ${LEWAM_INSTALL_CMAKEDIR} FILE lewamTargets.cmake)

# What lewamConfig.cmake must find before it loads the targets, per component: the imported targets a library links
# (its INTERFACE_LINK_LIBRARIES; a static library's private ones are there too, as $<LINK_ONLY:...>), its own and
# those of the package libraries it links, transitively. The config finds them only for the components a consumer
# asks for, and always for lewam::lewam, so a program on the model runtime alone needs no OpenCV, Eigen or JSON.
# A dependency is recorded as a key:
#   Threads, Eigen3, nlohmann_json   the package of that name (versions in lewamConfig.cmake.in)
#   OpenCV:<module>                  an opencv_<module> target: find_dependency(OpenCV COMPONENTS <modules>)
#   pkg:<prefix>                     a PkgConfig::<prefix> target: pkg_check_modules(<prefix> ... <modules>), the
#                                    modules named for that prefix in LEWAM_PKGCONFIG_DEPENDENCIES
# (PkgConfig:: targets are not GLOBAL: they are visible only in the directory that created them, hence the names
# here.) Any other imported target fails the configure here rather than the consumer's.
set(LEWAM_PKGCONFIG_DEPENDENCIES "LEWAM_EGL=egl" "LEWAM_GLESV2=glesv2")

# _lewam_dependency_key(<lib> <item> <out>): the key of one link item of <lib> that is no package library; "" when
# it needs nothing found (a plain library name or flag, a target of this build).
function(_lewam_dependency_key lib item out)
  set(${out} "" PARENT_SCOPE)
  if(item MATCHES "^::@")
    return()
  elseif(item STREQUAL "Threads::Threads")
    set(${out} Threads PARENT_SCOPE)
    return()
  elseif(item STREQUAL "Eigen3::Eigen")
    set(${out} Eigen3 PARENT_SCOPE)
    return()
  elseif(item STREQUAL "nlohmann_json::nlohmann_json")
    set(${out} nlohmann_json PARENT_SCOPE)
    return()
  elseif(item MATCHES "^opencv_([a-z0-9_]+)$")
    set(${out} OpenCV:${CMAKE_MATCH_1} PARENT_SCOPE)
    return()
  elseif(item MATCHES "^PkgConfig::(.+)$")
    set(prefix ${CMAKE_MATCH_1})
    foreach(e IN LISTS LEWAM_PKGCONFIG_DEPENDENCIES)
      if(e MATCHES "^${prefix}=")
        set(${out} pkg:${prefix} PARENT_SCOPE)
        return()
      endif()
    endforeach()
  elseif(NOT item MATCHES "::")
    if(NOT TARGET "${item}")
      return()  # a plain library name or a flag
    endif()
    get_target_property(imported "${item}" IMPORTED)
    if(NOT imported)
      return()
    endif()
  endif()
  message(FATAL_ERROR "LewamInstall: ${lib} links the imported target ${item}, which lewamConfig.cmake does not find: "
                      "add it to LEWAM_PKGCONFIG_DEPENDENCIES (a PkgConfig:: target) or to _lewam_dependency_key and "
                      "toolchain/cmake/lewamConfig.cmake.in")
endfunction()

# _lewam_dependency_keys(<lib> <out>): the keys of <lib> and of every package library it links.
function(_lewam_dependency_keys lib out)
  set(keys "")
  get_target_property(items ${lib} INTERFACE_LINK_LIBRARIES)
  if(items)
    foreach(i IN LISTS items)
      string(REGEX REPLACE "^\\$<LINK_ONLY:(.+)>$" "\\1" i "${i}")
      if(TARGET "${i}")
        get_target_property(aliased "${i}" ALIASED_TARGET)
        if(aliased)
          set(i ${aliased})
        endif()
      endif()
      if("${i}" IN_LIST _lewam_pkg_libs OR i STREQUAL "lewam_runtime")
        _lewam_dependency_keys(${i} sub)
        list(APPEND keys ${sub})
      else()
        _lewam_dependency_key(${lib} "${i}" k)
        list(APPEND keys ${k})
      endif()
    endforeach()
  endif()
  list(REMOVE_DUPLICATES keys)
  set(${out} "${keys}" PARENT_SCOPE)
endfunction()

set(LEWAM_CONFIG_DEPENDENCIES "")
foreach(_t IN LISTS _lewam_pkg_libs ITEMS lewam_runtime)
  get_target_property(_name ${_t} EXPORT_NAME)
  _lewam_dependency_keys(${_t} _keys)
  string(APPEND LEWAM_CONFIG_DEPENDENCIES "set(_lewam_needs_${_name} \"${_keys}\")\n")
endforeach()
foreach(_e IN LISTS LEWAM_PKGCONFIG_DEPENDENCIES)
  string(REPLACE "=" ";" _e "${_e}")
  list(GET _e 0 _prefix)
  list(GET _e 1 _modules)
  string(APPEND LEWAM_CONFIG_DEPENDENCIES "set(_lewam_pkgconfig_${_prefix} \"${_modules}\")\n")
endforeach()
configure_package_config_file(${CMAKE_CURRENT_LIST_DIR}/lewamConfig.cmake.in
                              ${CMAKE_BINARY_DIR}/cmake/lewamConfig.cmake
                              INSTALL_DESTINATION ${LEWAM_INSTALL_CMAKEDIR})
write_basic_package_version_file(${CMAKE_BINARY_DIR}/cmake/lewamConfigVersion.cmake
                                 VERSION ${PROJECT_VERSION} COMPATIBILITY SameMajorVersion)
install(FILES ${CMAKE_BINARY_DIR}/cmake/lewamConfig.cmake ${CMAKE_BINARY_DIR}/cmake/lewamConfigVersion.cmake
        DESTINATION ${LEWAM_INSTALL_CMAKEDIR})

# What the package must hold, relative to the prefix (tests/install and tests/arm64 check the .deb for it).
set(LEWAM_PACKAGE_FILES "")
foreach(_t IN LISTS _lewam_pkg_libs)
  get_target_property(_type ${_t} TYPE)
  if(_type STREQUAL "STATIC_LIBRARY")
    list(APPEND LEWAM_PACKAGE_FILES
         ${CMAKE_INSTALL_LIBDIR}/${CMAKE_STATIC_LIBRARY_PREFIX}${_t}${CMAKE_STATIC_LIBRARY_SUFFIX})
  endif()
endforeach()
foreach(_d IN LISTS _lewam_pkg_include_dirs)
  file(GLOB_RECURSE _hdrs RELATIVE ${_d} ${_d}/*.h ${_d}/*.hpp)
  list(TRANSFORM _hdrs PREPEND ${CMAKE_INSTALL_INCLUDEDIR}/)
  list(APPEND LEWAM_PACKAGE_FILES ${_hdrs})
endforeach()
if(CMAKE_BUILD_TYPE)
  string(TOLOWER ${CMAKE_BUILD_TYPE} _cfg)
else()
  set(_cfg noconfig)
endif()
foreach(_f lewamConfig.cmake lewamConfigVersion.cmake lewamTargets.cmake lewamTargets-${_cfg}.cmake)
  list(APPEND LEWAM_PACKAGE_FILES ${LEWAM_INSTALL_CMAKEDIR}/${_f})
endforeach()
list(REMOVE_DUPLICATES LEWAM_PACKAGE_FILES)
