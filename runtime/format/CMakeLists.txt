# lewam_format: the .lwm weight-file reader/writer shared by the exporter and the runtime (docs/format.md), and the
# weight layouts it stores (PANEL16 packing, bf16 rounding: lewam/format/panel16.h), which the kernels use.
# Depends on lewam_common only.
add_library(lewam_format STATIC
  src/crc32c.cpp
  src/model_config.cpp
  src/panel16.cpp
  src/task_names.cpp
  src/weight_file.cpp
  src/weight_writer.cpp)
target_include_directories(lewam_format PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_format PUBLIC lewam_common)
lewam_target_defaults(lewam_format)
