# lewam_model: the Policy = the LeWAM graph (graph.cpp) written once against the Backend interface (src/backend.h,
# an implementation header: the public API is include/lewam/policy.h), and its backends: the CPU backend
# (cpu_backend.cpp on lewam_kernels, its memory plan cpu_plan.cpp, the shared image preprocessing preprocess.cpp +
# resize.cpp).
add_library(lewam_model STATIC
  src/graph.cpp
  src/backend.cpp
  src/cpu_backend.cpp
  src/cpu_plan.cpp
  src/preprocess.cpp
  src/resize.cpp)
target_include_directories(lewam_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(lewam_model PUBLIC lewam_format lewam_kernels lewam_common Threads::Threads)
lewam_target_defaults(lewam_model)

# GLES backend (src/gles/, docs/gles.md): EGL + OpenGL ES 3.1 compute shaders. EGL and GLESv2 come from Debian's
# libegl-dev / libgles-dev (glvnd); the driver at run time is the GPU's, or Mesa's llvmpipe (libegl-mesa0,
# libgl1-mesa-dri) in CI.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LEWAM_EGL REQUIRED IMPORTED_TARGET egl)
pkg_check_modules(LEWAM_GLESV2 REQUIRED IMPORTED_TARGET glesv2)
target_sources(lewam_model PRIVATE
  src/gles/gles_context.cpp
  src/gles/gles_shaders.cpp
  src/gles/gles_timing.cpp
  src/gles/gles_backend.cpp)
target_link_libraries(lewam_model PUBLIC PkgConfig::LEWAM_EGL PkgConfig::LEWAM_GLESV2)
