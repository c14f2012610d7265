# install.consumer (tests/install/CMakeLists.txt): cmake -DBUILD_DIR= -DWORK= -DSOURCE= -DGENERATOR= -DCXX=
# -DDATADIR= -DCMAKEDIR= -P run_consumer.cmake. Every step must succeed; the last configure must fail.
set(prefix ${WORK}/prefix)
set(build ${WORK}/build)
file(REMOVE_RECURSE ${WORK})

function(run what)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
  message("---- ${what}\n${out}")
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "install.consumer: ${what} failed (exit ${rc})")
  endif()
endfunction()

run("install the build into ${prefix}" ${CMAKE_COMMAND} --install ${BUILD_DIR} --prefix ${prefix})
# Only the prefix: no package registry, and the consumer checks that lewam_DIR is the prefix's.
set(consumer_args -G ${GENERATOR} -DCMAKE_CXX_COMPILER=${CXX} -DCMAKE_BUILD_TYPE=Release
    -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF
    -DCMAKE_FIND_USE_SYSTEM_PACKAGE_REGISTRY=OFF -DLEWAM_EXPECTED_DIR=${prefix}/${CMAKEDIR})
run("configure the consumer" ${CMAKE_COMMAND} -S ${SOURCE} -B ${build} ${consumer_args})
run("build the consumer" ${CMAKE_COMMAND} --build ${build} --parallel 2)
run("lewam::lewam: Policy::create + infer" ${build}/lewam_consumer_policy ${prefix}/${DATADIR}/lewam/demo.lwm)
run("lewam::hal + lewam::hal_sim + lewam::control" ${build}/lewam_consumer_arms)

# lewam::lewam alone: no component named, so none of OpenCV, Eigen or JSON may be found; it must still build.
run("configure the lewam::lewam-only consumer" ${CMAKE_COMMAND} -S ${SOURCE} -B ${WORK}/policy_only ${consumer_args}
    -DLEWAM_CONSUMER_POLICY_ONLY=ON)
run("build the lewam::lewam-only consumer" ${CMAKE_COMMAND} --build ${WORK}/policy_only --parallel 2)

# A component the package does not have: find_package(... REQUIRED COMPONENTS) must refuse it by name.
execute_process(COMMAND ${CMAKE_COMMAND} -S ${SOURCE} -B ${WORK}/bogus ${consumer_args}
                        -DLEWAM_CONSUMER_EXTRA_COMPONENT=no_such_component
                RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
if(rc EQUAL 0 OR NOT out MATCHES "no_such_component")
  message(FATAL_ERROR "install.consumer: find_package(lewam COMPONENTS no_such_component) did not fail naming it "
                      "(exit ${rc}):\n${out}")
endif()
message("---- a missing component is refused:\n${out}")
message("install.consumer: OK")
