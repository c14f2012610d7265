# lewam_arena_plan: the exact activation-arena size from a config (linked by the exporter and the policy).
add_library(lewam_arena_plan STATIC src/arena_plan.cpp)
target_include_directories(lewam_arena_plan PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  ${CMAKE_CURRENT_SOURCE_DIR}/../format/include)
target_link_libraries(lewam_arena_plan PUBLIC lewam_kernels)
lewam_target_defaults(lewam_arena_plan)

# lewam_model: the Policy (preprocess, encoder, AdaFuse, predictor, Euler sampler) on lewam_format + lewam_kernels.
if(TARGET lewam_format)
  add_library(lewam_model STATIC src/policy.cpp src/resize.cpp)
  target_include_directories(lewam_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
    PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_link_libraries(lewam_model PUBLIC lewam_format lewam_kernels lewam_arena_plan lewam_common Threads::Threads)
  lewam_target_defaults(lewam_model)
endif()
