# The lewam Python package's tests (pytest, Debian's python3-pytest, run by Debian's /usr/bin/python3): each file is
# one ctest test. They need the package (target lewam-python), lewam-infer / lewam-export and the demo weights.
#
# Sanitizer builds: the extension is ASan/UBSan-instrumented but /usr/bin/python3 is not, so the sanitizer runtimes
# must be loaded first: the tests run with LD_PRELOAD of the compiler's libasan and libubsan, and with leak
# detection off (LeakSanitizer would report CPython's own allocations still live at interpreter exit; test_leak.py
# checks the module's part). TSan cannot be preloaded into an uninstrumented interpreter: no Python tests there.
#
# Cross builds: the sysroot's arm64 interpreter runs under qemu (LEWAM_PYTHON), and the tools the tests start
# (lewam-infer, lewam-export) get the same emulator (LEWAM_TOOL_EMULATOR, conftest.run). Native builds only:
# test_installed (the host's .deb layout, the host's interpreter) and test_leak (under qemu the process's RSS also
# holds the emulator's growing translation cache, and 1,000 emulated calls take minutes; the module's allocations
# are the same code on both).
if(NOT TARGET _lewam)
  return()
endif()
set(_py_env "LEWAM_BUILD_DIR=${CMAKE_BINARY_DIR}" "PYTHONPATH=${LEWAM_PYTHON_DIR}:${CMAKE_CURRENT_SOURCE_DIR}"
            "PYTHONDONTWRITEBYTECODE=1")
set(_py_tests policy robotwin threads leak bad_inputs export_inspect installed)
set(_py_labels "python;sanitize")
if(CMAKE_CROSSCOMPILING)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " _emu)
  list(APPEND _py_env "LEWAM_TOOL_EMULATOR=${_emu}")
  list(REMOVE_ITEM _py_tests installed leak)
  set(_py_labels "python;arm64")
endif()
if(LEWAM_SANITIZE MATCHES "thread")
  return()
elseif(LEWAM_SANITIZE MATCHES "address")
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libasan.so OUTPUT_VARIABLE _asan
                  OUTPUT_STRIP_TRAILING_WHITESPACE)
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libubsan.so OUTPUT_VARIABLE _ubsan
                  OUTPUT_STRIP_TRAILING_WHITESPACE)
  list(APPEND _py_env "LD_PRELOAD=${_asan}:${_ubsan}" "ASAN_OPTIONS=detect_leaks=0" "LEWAM_SANITIZED_BUILD=1")
endif()
foreach(t IN LISTS _py_tests)
  add_test(NAME python.${t}
           COMMAND ${LEWAM_PYTHON} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/test_${t}.py)
  set_tests_properties(python.${t} PROPERTIES LABELS "${_py_labels}" ENVIRONMENT "${_py_env}" TIMEOUT 600)
endforeach()
