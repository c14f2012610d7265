# lewam_format: the .lwm weight-file reader/writer shared by the exporter and the runtime (docs/format.md).
add_library(lewam_format STATIC
  src/crc32c.cpp
  src/model_config.cpp
  src/weight_file.cpp
  src/weight_writer.cpp)
target_include_directories(lewam_format PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_format PUBLIC lewam_common lewam_kernels)
lewam_target_defaults(lewam_format)
