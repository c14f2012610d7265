# Parity tests: the PyTorch oracle in tests/reference (Debian's /usr/bin/python3 with torch 1.13, CPU) generates tiny
# random checkpoints in the upstream layout plus expected per-stage outputs; lewam-export + lewam-infer must
# reproduce them. See README.md here for the layout and how to compare a dump from any lewam-infer binary.
#
# Tests per config C (cases are written to ${CMAKE_BINARY_DIR}/parity/C/):
#   parity.C.generate            make_case.py (fixture setup)                         labels: reference
#   parity.C.oracle_consistency  cached vs full-sequence oracle, fp32 vs fp64         labels: reference
#   parity.C.sensitivity         every used tensor / adaLN chunk / stat moves a stage labels: reference
#   parity.C.int8_smooth         the same for lewam-export --dtype int8 --smooth                   labels: parity;arm64
#   parity.C.{f32,bf16,int8}     export -> infer --dump-stages -> compare.py, once per CPU kernel path this
#                                machine has (--isa all: portable, avx2, avx512f, avx512bf16 / neon), the world
#                                model's observed / future features included (--future)   labels: parity;arm64
#   parity.C.export_{f32,bf16}   lewam-export alone: .lwm weights + tables vs oracle    labels: parity
#   parity.{a,c}.mutation        mutated gate/query/fuse bias must fail at the right stage, key bias must pass
#   parity.a_fuse_4x4.f32_steps3_shift2  export --steps 3 --shift 2.0 -> infer -> compare  labels: parity
#   parity.C.<run>.{f32,bf16}    RTC-guided inference (config "guided_runs", e.g. a_fuse_4x4.guided_d2_s6):
#                                infer --guide-* -> compare with expected_<run>/           labels: parity;arm64
#   parity.C.gles_{f32,bf16}, parity.C.<run>.gles_{f32,bf16}: the same through lewam-infer --backend gles (Mesa's
#                                llvmpipe where there is no GPU; docs/gles.md)            labels: gles;parity
# plus parity.oracle_crosscheck (resize, norms, schedule, RoPE table, safetensors)     labels: reference
set(LEWAM_REF_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../reference)
set(LEWAM_PARITY_OUT ${CMAKE_BINARY_DIR}/parity)
set(LEWAM_PARITY_CONFIGS "a_fuse_4x4;b_uneven_3x3;c_nofuse_patch7;d_h1_odd;e_grid2x8;f_h32_future" CACHE STRING
    "parity case configs (tests/reference/configs/<name>.json); e_grid2x8 is opt-in, see its comment; f_h32_future
    gives the world model's offsets 24 and 32 on a tiny model")

# The oracle needs Debian's python3-torch, which lives only behind /usr/bin/python3 (the python3 on PATH has no torch).
find_program(LEWAM_REFERENCE_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH
             DOC "Debian python3 with python3-torch, for the parity oracle")
if(NOT LEWAM_REFERENCE_PYTHON)
  add_test(NAME parity.reference_python_missing
           COMMAND ${CMAKE_COMMAND} "-DMSG=/usr/bin/python3 not found: install python3-torch (toolchain/install-deps.sh); the parity tests cannot run"
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/fail.cmake)
  set_tests_properties(parity.reference_python_missing PROPERTIES LABELS "reference;parity;arm64")
  return()
endif()
set(py ${LEWAM_REFERENCE_PYTHON})

add_test(NAME parity.oracle_crosscheck COMMAND ${py} ${LEWAM_REF_DIR}/selftest.py)
set_tests_properties(parity.oracle_crosscheck PROPERTIES LABELS "reference" TIMEOUT 120)

set(emulator_arg "")
if(CMAKE_CROSSCOMPILING_EMULATOR)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " emu)
  set(emulator_arg "--emulator=${emu}")
endif()

foreach(cfg IN LISTS LEWAM_PARITY_CONFIGS)
  set(case_dir ${LEWAM_PARITY_OUT}/${cfg})
  add_test(NAME parity.${cfg}.generate
           COMMAND ${py} ${LEWAM_REF_DIR}/make_case.py ${LEWAM_REF_DIR}/configs/${cfg}.json ${case_dir})
  set_tests_properties(parity.${cfg}.generate PROPERTIES FIXTURES_SETUP parity_case_${cfg}
                       LABELS "reference" TIMEOUT 120)

  add_test(NAME parity.${cfg}.oracle_consistency COMMAND ${py} ${LEWAM_REF_DIR}/selftest.py --case ${case_dir})
  add_test(NAME parity.${cfg}.sensitivity COMMAND ${py} ${LEWAM_REF_DIR}/sensitivity.py ${case_dir})
  set_tests_properties(parity.${cfg}.oracle_consistency parity.${cfg}.sensitivity PROPERTIES
                       FIXTURES_REQUIRED parity_case_${cfg} LABELS "reference" TIMEOUT 120)

  # exporter alone: every weight and precomputed table of the .lwm vs the oracle
  foreach(dtype f32 bf16)
    add_test(NAME parity.${cfg}.export_${dtype}
             COMMAND ${py} ${LEWAM_REF_DIR}/lwm_check.py ${case_dir} ${case_dir}/run/check_${dtype}.lwm
                     --export $<TARGET_FILE:lewam-export> --dtype ${dtype} ${emulator_arg})
    set_tests_properties(parity.${cfg}.export_${dtype} PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                         LABELS "parity" TIMEOUT 120)
  endforeach()
  if(cfg STREQUAL "a_fuse_4x4")  # exporter overrides --steps 3 --shift 2.0
    add_test(NAME parity.${cfg}.export_steps3_shift2
             COMMAND ${py} ${LEWAM_REF_DIR}/lwm_check.py ${case_dir} ${case_dir}/run/check_steps3_shift2.lwm
                     --export $<TARGET_FILE:lewam-export> --steps 3 --shift 2.0 ${emulator_arg})
    set_tests_properties(parity.${cfg}.export_steps3_shift2 PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                         LABELS "parity" TIMEOUT 120)
  endif()
  foreach(dtype f32 bf16 int8)  # int8: against expected_int8/, the fake-quant oracle (compare.py)
    add_test(NAME parity.${cfg}.${dtype}
             COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                     --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                     --dtype ${dtype} --work ${case_dir}/run ${emulator_arg} --isa all --future)
    set_tests_properties(parity.${cfg}.${dtype} PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                         LABELS "parity;arm64" TIMEOUT 300)
  endforeach()
  # The same oracle runs through the GLES backend (docs/gles.md; Mesa's llvmpipe where there is no GPU), in a work
  # directory of their own (run_case.py exports model_<dtype>.lwm there, and the CPU runs may be running in parallel).
  if(NOT CMAKE_CROSSCOMPILING)
    foreach(dtype f32 bf16)
      add_test(NAME parity.${cfg}.gles_${dtype}
               COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                       --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                       --dtype ${dtype} --work ${case_dir}/run_gles --backend gles --future)
      set_tests_properties(parity.${cfg}.gles_${dtype} PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                           LABELS "gles;parity" TIMEOUT 300)
    endforeach()
  endif()
  if(cfg STREQUAL "a_fuse_4x4" OR cfg STREQUAL "c_nofuse_patch7")  # end to end, a mutated tensor must fail
    add_test(NAME parity.${cfg}.mutation
             COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/mutation.py --case ${case_dir}
                     --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                     --work ${case_dir}/mutation ${emulator_arg})
    set_tests_properties(parity.${cfg}.mutation PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                         LABELS "parity" TIMEOUT 300)
  endif()
  # RTC-guided runs named in the config (guided_runs[].name)
  file(READ ${LEWAM_REF_DIR}/configs/${cfg}.json cfg_json)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${LEWAM_REF_DIR}/configs/${cfg}.json)
  string(JSON n_guided ERROR_VARIABLE no_guided LENGTH "${cfg_json}" guided_runs)
  if(NOT no_guided AND n_guided GREATER 0)
    math(EXPR last_guided "${n_guided} - 1")
    foreach(gi RANGE ${last_guided})
      string(JSON gname GET "${cfg_json}" guided_runs ${gi} name)
      foreach(dtype f32 bf16)
        add_test(NAME parity.${cfg}.${gname}.${dtype}
                 COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                         --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                         --dtype ${dtype} --guided ${gname} --work ${case_dir}/run ${emulator_arg})
        set_tests_properties(parity.${cfg}.${gname}.${dtype} PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                             LABELS "parity;arm64" TIMEOUT 300)
        if(NOT CMAKE_CROSSCOMPILING)  # and through the GLES backend (guided_update on the GPU)
          add_test(NAME parity.${cfg}.${gname}.gles_${dtype}
                   COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                           --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                           --dtype ${dtype} --guided ${gname} --work ${case_dir}/run_gles --backend gles)
          set_tests_properties(parity.${cfg}.${gname}.gles_${dtype} PROPERTIES FIXTURES_REQUIRED
                               parity_case_${cfg} LABELS "gles;parity" TIMEOUT 300)
        endif()
      endforeach()
    endforeach()
  endif()
  # int8 with --smooth (SmoothQuant folded into the LayerNorms): against expected_smooth_int8/, the oracle smoothing
  # the checkpoint as the exporter does (lewam_ref.smooth_checkpoint)
  add_test(NAME parity.${cfg}.int8_smooth
           COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                   --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                   --dtype int8 --extra smooth --work ${case_dir}/run ${emulator_arg} --isa all)
  set_tests_properties(parity.${cfg}.int8_smooth PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                       LABELS "parity;arm64" TIMEOUT 300)
  if(cfg STREQUAL "a_fuse_4x4")  # exporter overrides: lewam-export --steps 3 --shift 2.0 vs the oracle's schedule
    add_test(NAME parity.${cfg}.f32_steps3_shift2
             COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/run_case.py --case ${case_dir}
                     --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
                     --dtype f32 --extra steps3_shift2 --work ${case_dir}/run ${emulator_arg})
    set_tests_properties(parity.${cfg}.f32_steps3_shift2 PROPERTIES FIXTURES_REQUIRED parity_case_${cfg}
                         LABELS "parity" TIMEOUT 300)
  endif()
endforeach()

# Parity at the real model's sizes (not in ctest: ~15 GB of disk, ~10 GB of memory, 30-60 minutes on two cores):
# `cmake --build build/release --target parity-full` writes the full-size case (configs/full_size.json) into
# ${CMAKE_BINARY_DIR}/parity-full once and compares f32, bf16 and int8 on every kernel path and GLES, the world
# model's offsets included (full_size.py).
if(NOT CMAKE_CROSSCOMPILING)
  add_custom_target(parity-full
    COMMAND ${py} ${CMAKE_CURRENT_SOURCE_DIR}/full_size.py --case ${CMAKE_BINARY_DIR}/parity-full
            --export $<TARGET_FILE:lewam-export> --infer $<TARGET_FILE:lewam-infer>
    DEPENDS lewam-export lewam-infer
    USES_TERMINAL
    COMMENT "parity at full size: oracle vs runtime on a 1.03 B-parameter random checkpoint")
endif()
