# Project-wide compile settings, applied per target so that only our own code gets -Werror.
function(lewam_target_defaults tgt)
  target_compile_options(${tgt} PRIVATE -Wall -Wextra -Werror -Wno-psabi)
  target_compile_features(${tgt} PUBLIC cxx_std_20)
  if(LEWAM_NATIVE AND NOT CMAKE_CROSSCOMPILING)
    target_compile_options(${tgt} PRIVATE -march=native)
  endif()
endfunction()

# Sanitizers apply to everything built in the tree (tests included) so instrumented and plain code never mix.
if(LEWAM_SANITIZE)
  string(REPLACE ";" "," _lewam_san "${LEWAM_SANITIZE}")
  add_compile_options(-fsanitize=${_lewam_san} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${_lewam_san})
endif()
