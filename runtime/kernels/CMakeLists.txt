add_library(lewam_kernels STATIC src/pack.cpp)
target_include_directories(lewam_kernels PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
lewam_target_defaults(lewam_kernels)
