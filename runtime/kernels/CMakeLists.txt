# lewam_kernels: the kernel interface, the thread pool, the scalar references, on the PANEL16 layout of lewam_format.
# The AVX-512 code is compiled with per-function target attributes and chosen at run time, so the portable build
# (no -march=native) still uses it; nothing x86-only is built for aarch64 (the sources are guarded).
add_library(lewam_kernels STATIC
  src/kernels.cpp
  src/portable.cpp
  src/x86_avx512.cpp
  src/x86_avx2.cpp
  src/probe.cpp
  src/neon.cpp
  src/int8.cpp
  src/neon_i8.cpp
  src/thread_pool.cpp
  src/reference.cpp)
target_include_directories(lewam_kernels PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(lewam_kernels PUBLIC lewam_format Threads::Threads)
lewam_target_defaults(lewam_kernels)
