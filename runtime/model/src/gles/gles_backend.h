// The GLES backend: the graph's ops as OpenGL ES 3.1 compute shaders on an EGL context without a surface
// (docs/gles.md). create() finds the device, checks its limits, compiles every kernel, uploads every weight once
// into storage buffers and allocates every activation buffer and the K/V cache; the ops only enqueue dispatches, and
// download()/sync() are where the host waits. A lost context (GL_KHR_robustness reset) or a GL error makes
// sync()/download() return false with failure() saying why; the ops after it do nothing. The graph's stage
// announcements (begin_stage) drive the per-stage GPU timer (gles_timing.h) that gpu_stage_timings() reads.
#pragma once

#include <cstdint>
#include <memory>

#include "gles_context.h"
#include "gles_timing.h"
#include "backend.h"

namespace lewam::model {

Result<std::unique_ptr<Backend>> create_gles_backend(const ModelConfig& cfg, const format::WeightFile& file,
                                                     const BackendOptions& options);
// True when an EGL display offers a GLES 3.1 context whose renderer is a hardware GPU (not llvmpipe / softpipe /
// swrast / SwiftShader, nor Mesa's software EGL device). Creates and destroys a probe context.
bool gles_hardware_gpu_available() noexcept;

namespace gles {

struct TestHooks {
  // > 0: use min(this, GL_MAX_SHADER_STORAGE_BLOCK_SIZE) as the largest storage buffer (provokes the
  // out-of-GPU-memory refusal with a tiny model).
  int64_t max_buffer_bytes = 0;
};

class GlesBackend : public Backend {
 public:
  virtual const Capabilities& capabilities() const noexcept = 0;
  // How gpu_stage_timings() measures (gles_timing.h): false when the mode cannot be used here (query without
  // GL_EXT_disjoint_timer_query). A new mode starts a new, empty record.
  virtual bool set_timing(TimingMode mode) noexcept = 0;
  virtual TimingMode timing() const noexcept = 0;

  // ---- test hooks ----
  // The next sync()/download() sees a context reset, as glGetGraphicsResetStatus would report one (llvmpipe
  // never resets).
  virtual void simulate_context_reset() noexcept = 0;
  // Compiles and links `source` (a compute shader body after the shared preamble, without argument defines) as
  // create() compiles its kernels; the error carries the driver's info log.
  virtual Status compile_kernel_for_test(const char* name, const char* source) = 0;
  // Creates (and deletes again) a storage buffer of `bytes` through create()'s allocation path (limits,
  // GL_OUT_OF_MEMORY).
  virtual Status allocate_buffer_for_test(const char* what, int64_t bytes) = 0;
};

Result<std::unique_ptr<GlesBackend>> create(const ModelConfig& cfg, const format::WeightFile& file,
                                            const BackendOptions& options, const TestHooks& hooks = {});

}  // namespace gles
}  // namespace lewam::model
