add_library(lewam_common INTERFACE)
target_include_directories(lewam_common INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
