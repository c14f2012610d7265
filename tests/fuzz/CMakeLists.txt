# libFuzzer targets (preset `fuzz`: clang, -fsanitize=fuzzer + ASan + UBSan). Each fuzz-<what> has a seed corpus in
# corpus/<what>/; ctest (label fuzz) runs each for LEWAM_FUZZ_SECONDS over a scratch copy of it, failing on any
# crash, leak, sanitizer report or broken invariant. toolchain/fuzz.sh runs longer campaigns.
set(LEWAM_FUZZ_SECONDS 30 CACHE STRING "Seconds per fuzz target in the ctest pass (label fuzz)")
set(LEWAM_FUZZ_CORPUS ${CMAKE_CURRENT_SOURCE_DIR}/corpus)

add_custom_target(fuzz-all)
# lewam_fuzz(<what> <sources> LIBS <libs>): the executable fuzz-<what> and its ctest fuzz.<what>.
function(lewam_fuzz what)
  cmake_parse_arguments(F "" "" "SOURCES;LIBS" ${ARGN})
  set(t fuzz-${what})
  add_executable(${t} ${F_SOURCES})
  target_link_libraries(${t} PRIVATE ${F_LIBS})
  target_link_options(${t} PRIVATE -fsanitize=fuzzer)
  target_include_directories(${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  lewam_target_defaults(${t})
  add_dependencies(fuzz-all ${t})
  # New inputs and crash artifacts go to a scratch directory; the committed seeds are only read.
  add_test(NAME fuzz.${what}
           COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/run_fuzz.sh $<TARGET_FILE:${t}> ${LEWAM_FUZZ_SECONDS}
                   ${CMAKE_CURRENT_BINARY_DIR}/scratch/${what} ${LEWAM_FUZZ_CORPUS}/${what})
  set_tests_properties(fuzz.${what} PROPERTIES LABELS fuzz TIMEOUT 300)
endfunction()

lewam_fuzz(weight-file SOURCES fuzz_weight_file.cpp LIBS lewam_model)
lewam_fuzz(safetensors SOURCES fuzz_safetensors.cpp LIBS lewam_exporter)
lewam_fuzz(checkpoint-config SOURCES fuzz_checkpoint_config.cpp LIBS lewam_exporter lewam_model)
target_include_directories(fuzz-checkpoint-config PRIVATE ${PROJECT_SOURCE_DIR}/runtime/model/src)  # backend.h
lewam_fuzz(piper-codec SOURCES fuzz_piper_codec.cpp LIBS lewam_hal)
lewam_fuzz(fake-piper-commands SOURCES fuzz_fake_piper_commands.cpp LIBS lewam_fake_piper)
lewam_fuzz(image SOURCES fuzz_image.cpp LIBS lewam_image lewam_exporter)

# Writes the seed corpora (tests/fuzz/corpus/*; toolchain/fuzz.sh --seeds). Not a fuzzer, not part of fuzz-all.
add_executable(lewam-fuzz-seeds EXCLUDE_FROM_ALL make_seeds.cpp ../exporter/tiny_checkpoint.cpp)
target_link_libraries(lewam-fuzz-seeds PRIVATE lewam_exporter lewam_hal lewam_fake_piper lewam_image)
target_include_directories(lewam-fuzz-seeds PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/../exporter)
lewam_target_defaults(lewam-fuzz-seeds)
