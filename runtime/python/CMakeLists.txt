# The lewam Python package (docs/python.md): the native module _lewam (pybind11, Debian's pybind11-dev) on the
# runtime, the exporter and the format, plus the pure-Python lewam/__init__.py and lewam/robotwin.py. The build puts
# the package in <build>/python/lewam (PYTHONPATH=<build>/python); the .deb installs it where Debian's
# /usr/bin/python3 finds it (/usr/lib/python3/dist-packages/lewam).
#
# Cross builds take the target's Python from the arm64 sysroot (toolchain/install-cross.sh: libpython3.11-dev,
# pybind11-dev, python3.11 with NumPy and pytest): its headers, and its interpreter run under qemu for the module's
# file-name suffix and for the tests. pybind11's own CMake helpers would query the host's interpreter, so the module
# is declared here as pybind11_add_module declares it (MODULE, no prefix, the interpreter's suffix, hidden
# visibility); pybind11 is headers only.
if(CMAKE_CROSSCOMPILING)
  set(_target_python "${CMAKE_SYSROOT}/usr/bin/python3.11")
  find_path(LEWAM_TARGET_PYTHON_INCLUDE Python.h PATH_SUFFIXES python3.11)
  find_path(LEWAM_TARGET_PYBIND11_INCLUDE pybind11/pybind11.h)
  set(_suffix "")
  if(EXISTS "${_target_python}")
    execute_process(COMMAND ${CMAKE_CROSSCOMPILING_EMULATOR} ${_target_python} -c
                            "import sysconfig, numpy; print(sysconfig.get_config_var('EXT_SUFFIX'))"
                    OUTPUT_VARIABLE _suffix OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc ERROR_QUIET)
    if(NOT _rc EQUAL 0)
      set(_suffix "")
    endif()
  endif()
  if(NOT LEWAM_TARGET_PYTHON_INCLUDE OR NOT LEWAM_TARGET_PYBIND11_INCLUDE OR _suffix STREQUAL "")
    message(FATAL_ERROR "lewam Python module (cross): the arm64 sysroot lacks Python 3.11 (headers, interpreter, "
                        "NumPy) or pybind11; run toolchain/install-deps.sh --cross as root")
  endif()
  set(LEWAM_PYTHON_DIR ${CMAKE_BINARY_DIR}/python CACHE INTERNAL "Build-tree folder holding the lewam package")
  set(LEWAM_PYTHON ${CMAKE_CROSSCOMPILING_EMULATOR} ${_target_python} CACHE INTERNAL
      "The interpreter the module is built for (tests/python): the sysroot's, under qemu")
  add_library(_lewam MODULE src/module.cpp src/policy_binding.cpp src/files_binding.cpp)
  target_include_directories(_lewam SYSTEM PRIVATE ${LEWAM_TARGET_PYTHON_INCLUDE} ${LEWAM_TARGET_PYBIND11_INCLUDE})
  set_target_properties(_lewam PROPERTIES PREFIX "" SUFFIX "${_suffix}")
  message(STATUS "lewam Python module (cross): ${_target_python}, suffix ${_suffix}")
else()
  # Debian's interpreter (the one the .deb serves and the tests run), not another python3 first on PATH.
  if(NOT DEFINED Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(Python3_EXECUTABLE /usr/bin/python3)
  endif()
  find_package(Python3 COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG QUIET)
  if(NOT Python3_Development.Module_FOUND OR NOT pybind11_FOUND)
    message(FATAL_ERROR "lewam Python module: needs python3-dev and pybind11-dev (run toolchain/install-deps.sh as root)")
  endif()
  set(LEWAM_PYTHON_DIR ${CMAKE_BINARY_DIR}/python CACHE INTERNAL "Build-tree folder holding the lewam package")
  set(LEWAM_PYTHON ${Python3_EXECUTABLE} CACHE INTERNAL "The interpreter the module is built for (tests/python)")
  pybind11_add_module(_lewam MODULE NO_EXTRAS src/module.cpp src/policy_binding.cpp src/files_binding.cpp)
endif()
target_link_libraries(_lewam PRIVATE lewam_model lewam_exporter lewam_format)
lewam_target_defaults(_lewam)
set_target_properties(_lewam PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${LEWAM_PYTHON_DIR}/lewam
                                        CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)

# The pure-Python files next to the module, re-copied when they change.
set(_lewam_py_files __init__.py robotwin.py)
set(_lewam_py_out "")
foreach(f IN LISTS _lewam_py_files)
  add_custom_command(OUTPUT ${LEWAM_PYTHON_DIR}/lewam/${f}
    COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/lewam/${f} ${LEWAM_PYTHON_DIR}/lewam/${f}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/lewam/${f} VERBATIM)
  list(APPEND _lewam_py_out ${LEWAM_PYTHON_DIR}/lewam/${f})
endforeach()
add_custom_target(lewam-python ALL DEPENDS ${_lewam_py_out} _lewam)

set(LEWAM_PYTHON_INSTALL_DIR lib/python3/dist-packages/lewam)
install(TARGETS _lewam LIBRARY DESTINATION ${LEWAM_PYTHON_INSTALL_DIR})
foreach(f IN LISTS _lewam_py_files)
  install(FILES lewam/${f} DESTINATION ${LEWAM_PYTHON_INSTALL_DIR})
endforeach()
