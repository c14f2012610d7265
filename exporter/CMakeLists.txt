# lewam_exporter (library, used by tests) and lewam-export (CLI): upstream checkpoint → .lwm (docs/format.md). On
# lewam_format alone (the file and its weight layouts): the exporter depends on no runtime library.
add_library(lewam_exporter STATIC
  src/safetensors.cpp
  src/checkpoint.cpp
  src/synthetic.cpp
  src/precompute.cpp
  src/convert.cpp)
target_include_directories(lewam_exporter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(lewam_exporter PUBLIC lewam_format lewam_common nlohmann_json::nlohmann_json)
# The precomputed tables mirror upstream fp32 arithmetic op by op; no FMA contraction.
target_compile_options(lewam_exporter PRIVATE -ffp-contract=off)
lewam_target_defaults(lewam_exporter)

add_executable(lewam-export src/main.cpp)
target_link_libraries(lewam-export PRIVATE lewam_exporter)
lewam_target_defaults(lewam-export)
if(LEWAM_STATIC_CLIS)
  target_link_options(lewam-export PRIVATE -static)
endif()
install(TARGETS lewam-export RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
