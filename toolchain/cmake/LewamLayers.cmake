# The layers of the tree and the check that dependencies point one way (docs/architecture.md, "Targets and
# dependencies"). A library belongs to the layer of the directory that defines it:
#
#   0 runtime/common                      lewam_common
#   1 runtime/format, runtime/geometry    lewam_format (incl. the PANEL16 layout), lewam_geometry
#   2 runtime/kernels                     lewam_kernels
#   3 runtime/model                       lewam_model (every backend)
#   4 runtime/image, exporter, hal/core   lewam_image, lewam_exporter, lewam_hal_core
#   5 hal/driver                          lewam_hal (the production driver: no simulator)
#   6 hal/sim                             lewam_fake_piper, lewam_hal_sim
#   7 runtime/control                     lewam_control
#   applications: the CLIs (runtime/tools/*, hal/tools, lewam-export, lewam-fake-piper) and the tests, which may
#   link everything; executables are never checked.
#
# lewam_check_layers() (called at the end of the top-level CMakeLists) fails the configure when a library links a
# library of its own or a higher layer in another directory, or a library of no layer (an application's or a test's).
# Libraries in the same directory may link each other. LEWAM_LAYER_DIRS may be set before this file is included (the
# layers.* tests do, on a fixture project); the directories are relative to PROJECT_SOURCE_DIR.
if(NOT DEFINED LEWAM_LAYER_DIRS)
  set(LEWAM_LAYER_DIRS
    runtime/common=0
    runtime/format=1 runtime/geometry=1
    runtime/kernels=2
    runtime/model=3
    runtime/image=4 exporter=4 hal/core=4
    hal/driver=5
    hal/sim=6
    runtime/control=7)
endif()

# lewam_layer_of_dir(<abs dir> <out>): the layer number of a source directory, or "" when it has none.
function(lewam_layer_of_dir dir out)
  set(${out} "" PARENT_SCOPE)
  foreach(e IN LISTS LEWAM_LAYER_DIRS)
    string(REPLACE "=" ";" e "${e}")
    list(GET e 0 d)
    list(GET e 1 l)
    if(dir STREQUAL "${PROJECT_SOURCE_DIR}/${d}")
      set(${out} ${l} PARENT_SCOPE)
      return()
    endif()
  endforeach()
endfunction()

# lewam_library_targets(<out>): every library (static, shared, object or interface; not imported, not an alias)
# defined in a layer directory, in layer order. These are the libraries of the lewam package (LewamInstall.cmake).
function(lewam_library_targets out)
  set(libs "")
  foreach(e IN LISTS LEWAM_LAYER_DIRS)
    string(REPLACE "=" ";" e "${e}")
    list(GET e 0 d)
    get_property(targets DIRECTORY ${PROJECT_SOURCE_DIR}/${d} PROPERTY BUILDSYSTEM_TARGETS)
    foreach(t IN LISTS targets)
      get_target_property(type ${t} TYPE)
      if(type MATCHES "^(STATIC|SHARED|MODULE|OBJECT|INTERFACE)_LIBRARY$")
        list(APPEND libs ${t})
      endif()
    endforeach()
  endforeach()
  set(${out} ${libs} PARENT_SCOPE)
endfunction()

# A link item as written (x, $<LINK_ONLY:x>, $<BUILD_INTERFACE:x>, ::@(directory-id);x ...) -> the target it names,
# with aliases resolved, or "" when it names no target of this build.
function(_lewam_link_item_target item out)
  set(${out} "" PARENT_SCOPE)
  string(REGEX REPLACE "^\\$<(LINK_ONLY|BUILD_INTERFACE|BUILD_LOCAL_INTERFACE):(.+)>$" "\\2" item "${item}")
  if(item MATCHES "[$<>]" OR NOT TARGET "${item}")
    return()
  endif()
  get_target_property(aliased "${item}" ALIASED_TARGET)
  if(aliased)
    set(item ${aliased})
  endif()
  get_target_property(imported "${item}" IMPORTED)
  if(NOT imported)
    set(${out} ${item} PARENT_SCOPE)
  endif()
endfunction()

function(lewam_check_layers)
  lewam_library_targets(libs)
  set(errors "")
  foreach(t IN LISTS libs)
    get_target_property(dir ${t} SOURCE_DIR)
    lewam_layer_of_dir(${dir} layer)
    file(RELATIVE_PATH rel ${PROJECT_SOURCE_DIR} ${dir})
    set(items "")
    foreach(prop LINK_LIBRARIES INTERFACE_LINK_LIBRARIES)
      get_target_property(v ${t} ${prop})
      if(v)
        list(APPEND items ${v})
      endif()
    endforeach()
    list(REMOVE_DUPLICATES items)
    foreach(item IN LISTS items)
      _lewam_link_item_target("${item}" dep)
      if(NOT dep OR dep STREQUAL t)
        continue()
      endif()
      get_target_property(ddir ${dep} SOURCE_DIR)
      if(ddir STREQUAL dir)
        continue()
      endif()
      lewam_layer_of_dir(${ddir} dlayer)
      file(RELATIVE_PATH drel ${PROJECT_SOURCE_DIR} ${ddir})
      if(dlayer STREQUAL "")
        string(APPEND errors "\n  ${t} (${rel}, layer ${layer}) links ${dep} (${drel}), which is no library layer "
                             "(an application's or a test's target)")
      elseif(NOT dlayer LESS layer)
        string(APPEND errors "\n  ${t} (${rel}, layer ${layer}) links ${dep} (${drel}, layer ${dlayer}): a library "
                             "may only link libraries of lower layers")
      endif()
    endforeach()
  endforeach()
  if(errors)
    message(FATAL_ERROR "lewam_check_layers: dependencies must point down the layers "
                        "(toolchain/cmake/LewamLayers.cmake):${errors}")
  endif()
  list(LENGTH libs n)
  message(STATUS "Layer check: ${n} libraries, every link points to a lower layer")
endfunction()
