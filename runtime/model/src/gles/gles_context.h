// EGL + OpenGL ES 3.1 headless context for the GLES compute backend (docs/gles.md).
//
// Display, in this order: EGL_EXT_platform_device (headless NVIDIA, Mesa; hardware devices before Mesa's software
// device; LEWAM_GLES_DEVICE=N picks device N of eglQueryDevicesEXT), then EGL_MESA_platform_surfaceless, then
// eglGetDisplay(EGL_DEFAULT_DISPLAY). On the first display that initialises and gives a GLES 3.1 context without a
// surface, the context is created with reset notification (EGL_EXT_create_context_robustness, lose context on reset)
// when the display offers it. The capabilities the backend depends on are read and checked (check_requirements).
//
// A context is current on at most one thread. The backend makes it current lazily on the thread that calls it
// (acquire) and releases it at every host synchronisation point (release), so create() on one thread and infer() on
// another works.
//
// Every GL object this backend creates goes through the gen_* / create_* wrappers below, which count the calls
// (gl_objects_created) so a test can prove that no op creates one.
#pragma once

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GLES3/gl31.h>

#include <cstdint>
#include <memory>
#include <string>

#include "lewam/status.h"

namespace lewam::model::gles {

// ---- counted object creation (every glGen* / glCreate* call of the backend) ----
uint64_t gl_objects_created() noexcept;
GLuint gen_buffer() noexcept;
void gen_queries(GLsizei n, GLuint* out) noexcept;
GLuint create_shader(GLenum type) noexcept;
GLuint create_program() noexcept;

// Extension and GLES 3.2 entry points, looked up with eglGetProcAddress (null when absent).
struct GlExt {
  // GL_EXT_disjoint_timer_query
  void(GL_APIENTRY* gen_queries)(GLsizei, GLuint*) = nullptr;
  void(GL_APIENTRY* delete_queries)(GLsizei, const GLuint*) = nullptr;
  void(GL_APIENTRY* begin_query)(GLenum, GLuint) = nullptr;
  void(GL_APIENTRY* end_query)(GLenum) = nullptr;
  void(GL_APIENTRY* get_query_objectui64v)(GLuint, GLenum, GLuint64*) = nullptr;
  void(GL_APIENTRY* get_query_objectuiv)(GLuint, GLenum, GLuint*) = nullptr;
  void(GL_APIENTRY* query_counter)(GLuint, GLenum) = nullptr;
  void(GL_APIENTRY* get_queryiv)(GLenum, GLenum, GLint*) = nullptr;
  // glGetGraphicsResetStatus (GLES 3.2), ...KHR (GL_KHR_robustness) or ...EXT (GL_EXT_robustness)
  GLenum(GL_APIENTRY* get_graphics_reset_status)() = nullptr;
};

struct Capabilities {
  std::string display;           // "EGL device 0 (EGL_EXT_platform_device)", "surfaceless", "default"
  std::string egl_vendor, egl_version;
  std::string gl_version, gl_renderer, gl_vendor, glsl_version;
  int gles_major = 0, gles_minor = 0;
  int64_t max_ssbo_bytes = 0;            // GL_MAX_SHADER_STORAGE_BLOCK_SIZE
  int64_t max_shared_bytes = 0;          // GL_MAX_COMPUTE_SHARED_MEMORY_SIZE
  int max_invocations = 0;               // GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS
  int max_group_size[3] = {0, 0, 0};     // GL_MAX_COMPUTE_WORK_GROUP_SIZE
  int max_group_count[3] = {0, 0, 0};    // GL_MAX_COMPUTE_WORK_GROUP_COUNT
  int max_compute_ssbo_blocks = 0;       // GL_MAX_COMPUTE_SHADER_STORAGE_BLOCKS
  int max_ssbo_bindings = 0;             // GL_MAX_SHADER_STORAGE_BUFFER_BINDINGS
  bool timer_query = false;              // GL_EXT_disjoint_timer_query
  int timestamp_bits = 0;                // GL_QUERY_COUNTER_BITS_EXT of GL_TIMESTAMP_EXT (0: no timestamps)
  bool robustness = false;               // GL_KHR_robustness / GL_EXT_robustness / GLES 3.2
  bool reset_notification = false;       // the context was created with lose-context-on-reset notification
  bool software = false;                 // llvmpipe / softpipe / swrast / SwiftShader, or EGL_MESA_device_software
  std::string extensions;                // GL_EXTENSIONS, space-separated
  // One paragraph for logs and lewam-bench: renderer, version, limits, the extensions the backend uses.
  std::string summary() const;
};

// What the backend's shaders need: the GLES 3.1 minimums its kernels are written against.
struct Requirements {
  int64_t shared_bytes = 0;   // largest shared-memory footprint of a kernel
  int invocations = 0;        // largest work group (x·y·z)
  int group_x = 0, group_y = 0;
  int ssbo_blocks = 0;        // most storage blocks one kernel binds
};

class GlesContext {
 public:
  // Finds a display and creates the context (see the file comment). Errors say which displays were tried and why
  // each failed ("no EGL display", "no GLES 3.1 context"); the context is not current afterwards.
  static Result<std::unique_ptr<GlesContext>> create();
  ~GlesContext();
  GlesContext(const GlesContext&) = delete;
  GlesContext& operator=(const GlesContext&) = delete;

  // Makes the context current on the calling thread (no-op when it already is). False when EGL refuses (e.g. the
  // context is current on another thread).
  bool acquire() noexcept;
  void release() noexcept;
  const Capabilities& caps() const { return caps_; }
  const GlExt& ext() const { return ext_; }
  Status check_requirements(const Requirements& r) const;

 private:
  GlesContext() = default;
  Status init_context(EGLDisplay dpy, const std::string& display_name, bool software_device);
  EGLDisplay dpy_ = EGL_NO_DISPLAY;
  EGLContext ctx_ = EGL_NO_CONTEXT;
  Capabilities caps_;
  GlExt ext_;
};

// True when the renderer string names a software rasteriser (llvmpipe, softpipe, swrast, SwiftShader).
bool is_software_renderer(const std::string& renderer);

// True when a GLES 3.1 context on a hardware GPU can be created. When EGL_EXT_platform_device lists only Mesa's
// software device (EGL_MESA_device_software), it answers false without initialising a display (no driver is loaded);
// otherwise it creates a context as GlesContext::create() and checks the renderer.
bool probe_hardware_gpu();

}  // namespace lewam::model::gles
