# A project outside the lewam tree, built against an installed lewam package (tests/install, install.consumer):
#   cmake -S tests/install/consumer -B <dir> -DCMAKE_PREFIX_PATH=<lewam prefix>
cmake_minimum_required(VERSION 3.25)
project(lewam_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

# -DLEWAM_CONSUMER_POLICY_ONLY=ON: a consumer of lewam::lewam alone (no components), for which the package must
# find what the model runtime needs and none of the other components' dependencies.
if(LEWAM_CONSUMER_POLICY_ONLY)
  find_package(lewam 0.1 CONFIG REQUIRED)
else()
  find_package(lewam 0.1 CONFIG REQUIRED COMPONENTS lewam hal hal_sim control ${LEWAM_CONSUMER_EXTRA_COMPONENT})
endif()
message(STATUS "lewam ${lewam_VERSION} from ${lewam_DIR}")
if(DEFINED LEWAM_EXPECTED_DIR AND NOT lewam_DIR STREQUAL LEWAM_EXPECTED_DIR)
  message(FATAL_ERROR "found lewam in ${lewam_DIR}, expected ${LEWAM_EXPECTED_DIR}")
endif()

# The model runtime: Policy::create() on a .lwm file, infer().
add_executable(lewam_consumer_policy main.cpp)
target_link_libraries(lewam_consumer_policy PRIVATE lewam::lewam)
if(LEWAM_CONSUMER_POLICY_ONLY)
  foreach(t opencv_core Eigen3::Eigen nlohmann_json::nlohmann_json)
    if(TARGET ${t})
      message(FATAL_ERROR "find_package(lewam) without components found ${t}, which lewam::lewam does not need")
    endif()
  endforeach()
  return()
endif()

# The arms and the control runtime: simulated arms (lewam::hal_sim on the driver, lewam::hal) behind the safety
# layer (lewam::control).
add_executable(lewam_consumer_arms arms_main.cpp)
target_link_libraries(lewam_consumer_arms PRIVATE lewam::hal lewam::hal_sim lewam::control)
