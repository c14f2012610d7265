# Tests of lewam_geometry: FK against the independent numpy oracle (tests/reference/piper_fk_ref.py, >= 100
# random configurations within 1e-9 m) and hand-derived poses, segment distances, the capsule checks, the config.

add_executable(lewam-geometry-fk fk_checker.cpp)
target_link_libraries(lewam-geometry-fk PRIVATE lewam_geometry)
lewam_target_defaults(lewam-geometry-fk)

add_executable(test_geometry test_geometry.cpp)
target_link_libraries(test_geometry PRIVATE lewam_geometry GTest::gtest_main)
lewam_target_defaults(test_geometry)
lewam_gtest(test_geometry "geometry." "geometry;sanitize")

# The oracle needs numpy: Debian's /usr/bin/python3 (python3-numpy; the python3 on PATH may lack it).
find_program(LEWAM_NUMPY_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH
             DOC "python3 with numpy, for the FK oracle")
if(LEWAM_NUMPY_PYTHON AND NOT CMAKE_CROSSCOMPILING)
  add_test(NAME geometry.fk_oracle
           COMMAND ${LEWAM_NUMPY_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/../reference/piper_fk_ref.py
                   $<TARGET_FILE:lewam-geometry-fk> --n 200)
  set_tests_properties(geometry.fk_oracle PROPERTIES LABELS "geometry;reference" TIMEOUT 60)
endif()
