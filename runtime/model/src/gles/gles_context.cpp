#include "gles_context.h"

#include <GLES2/gl2ext.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace lewam::model::gles {

namespace {

std::atomic<uint64_t> g_created{0};

bool has_word(const char* list, const char* word) {
  if (!list) return false;
  const size_t n = std::strlen(word);
  for (const char* p = list; (p = std::strstr(p, word)) != nullptr; p += n) {
    const bool start = p == list || p[-1] == ' ';
    const bool end = p[n] == '\0' || p[n] == ' ';
    if (start && end) return true;
  }
  return false;
}

const char* egl_error_name(EGLint e) {
  switch (e) {
    case EGL_SUCCESS: return "EGL_SUCCESS";
    case EGL_NOT_INITIALIZED: return "EGL_NOT_INITIALIZED";
    case EGL_BAD_ACCESS: return "EGL_BAD_ACCESS";
    case EGL_BAD_ALLOC: return "EGL_BAD_ALLOC";
    case EGL_BAD_ATTRIBUTE: return "EGL_BAD_ATTRIBUTE";
    case EGL_BAD_CONFIG: return "EGL_BAD_CONFIG";
    case EGL_BAD_CONTEXT: return "EGL_BAD_CONTEXT";
    case EGL_BAD_DISPLAY: return "EGL_BAD_DISPLAY";
    case EGL_BAD_MATCH: return "EGL_BAD_MATCH";
    case EGL_BAD_PARAMETER: return "EGL_BAD_PARAMETER";
    case EGL_CONTEXT_LOST: return "EGL_CONTEXT_LOST";
    default: break;
  }
  return "EGL error";
}

std::string egl_error() {
  const EGLint e = eglGetError();
  char buf[64];
  std::snprintf(buf, sizeof buf, "%s (0x%04x)", egl_error_name(e), static_cast<unsigned>(e));
  return buf;
}

std::string gl_string(GLenum name) {
  const GLubyte* s = glGetString(name);
  return s ? reinterpret_cast<const char*>(s) : "";
}

template <class F>
F proc(const char* name) {
  return reinterpret_cast<F>(eglGetProcAddress(name));
}

// "OpenGL ES 3.2 Mesa 22.3.6" → 3, 2 (GLES version strings start with "OpenGL ES N.M").
bool parse_gles_version(const std::string& v, int& major, int& minor) {
  const char* p = std::strstr(v.c_str(), "OpenGL ES");
  if (!p) return false;
  p += 9;
  while (*p == ' ' || *p == '-' || (*p >= 'A' && *p <= 'Z')) ++p;  // "OpenGL ES-CM 1.1", "OpenGL ES 3.2"
  return std::sscanf(p, "%d.%d", &major, &minor) == 2;
}

}  // namespace

uint64_t gl_objects_created() noexcept { return g_created.load(std::memory_order_relaxed); }

GLuint gen_buffer() noexcept {
  g_created.fetch_add(1, std::memory_order_relaxed);
  GLuint b = 0;
  glGenBuffers(1, &b);
  return b;
}

void gen_queries(GLsizei n, GLuint* out) noexcept {
  g_created.fetch_add(1, std::memory_order_relaxed);
  auto fn = proc<void(GL_APIENTRY*)(GLsizei, GLuint*)>("glGenQueriesEXT");
  if (fn)
    fn(n, out);
  else
    glGenQueries(n, out);
}

GLuint create_shader(GLenum type) noexcept {
  g_created.fetch_add(1, std::memory_order_relaxed);
  return glCreateShader(type);
}

GLuint create_program() noexcept {
  g_created.fetch_add(1, std::memory_order_relaxed);
  return glCreateProgram();
}

bool is_software_renderer(const std::string& renderer) {
  for (const char* s : {"llvmpipe", "softpipe", "swrast", "SwiftShader", "Software Rasterizer"})
    if (renderer.find(s) != std::string::npos) return true;
  return false;
}

bool probe_hardware_gpu() {
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  auto query_devices = proc<PFNEGLQUERYDEVICESEXTPROC>("eglQueryDevicesEXT");
  auto query_device_string = proc<PFNEGLQUERYDEVICESTRINGEXTPROC>("eglQueryDeviceStringEXT");
  if (has_word(client, "EGL_EXT_platform_device") && query_devices && query_device_string) {
    EGLDeviceEXT devices[32];
    EGLint n = 0;
    if (!query_devices(32, devices, &n)) n = 0;
    bool any_hardware = false;
    for (EGLint i = 0; i < n; ++i)
      if (!has_word(query_device_string(devices[i], EGL_EXTENSIONS), "EGL_MESA_device_software")) any_hardware = true;
    if (!any_hardware) return false;
  }
  auto c = GlesContext::create();
  return c && !c.value()->caps().software;
}

std::string Capabilities::summary() const {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%s | %s | GLSL %s | display %s (EGL %s, %s) | max SSBO %lld MiB, shared %lld KiB, %d invocations, "
                "group size %dx%dx%d, %d compute SSBO blocks | timer query %s, robustness %s%s",
                gl_renderer.c_str(), gl_version.c_str(), glsl_version.c_str(), display.c_str(), egl_version.c_str(),
                egl_vendor.c_str(), static_cast<long long>(max_ssbo_bytes >> 20),
                static_cast<long long>(max_shared_bytes >> 10), max_invocations, max_group_size[0],
                max_group_size[1], max_group_size[2], max_compute_ssbo_blocks,
                timer_query ? (timestamp_bits > 0 ? "yes (timestamps)" : "yes (time elapsed)") : "no",
                robustness ? "yes" : "no", reset_notification ? " (reset notification on)" : "");
  return buf;
}

Status GlesContext::check_requirements(const Requirements& r) const {
  std::string bad;
  auto need = [&](const char* what, int64_t have, int64_t want) {
    if (have < want)
      bad += std::string(bad.empty() ? "" : "; ") + what + " = " + std::to_string(have) + ", the kernels need " +
             std::to_string(want);
  };
  need("GL_MAX_COMPUTE_SHARED_MEMORY_SIZE", caps_.max_shared_bytes, r.shared_bytes);
  need("GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS", caps_.max_invocations, r.invocations);
  need("GL_MAX_COMPUTE_WORK_GROUP_SIZE[0]", caps_.max_group_size[0], r.group_x);
  need("GL_MAX_COMPUTE_WORK_GROUP_SIZE[1]", caps_.max_group_size[1], r.group_y);
  need("GL_MAX_COMPUTE_SHADER_STORAGE_BLOCKS", caps_.max_compute_ssbo_blocks, r.ssbo_blocks);
  need("GL_MAX_SHADER_STORAGE_BUFFER_BINDINGS", caps_.max_ssbo_bindings, r.ssbo_blocks);
  // The kernels split large 1-D dispatches over x and y; 65535 is the GLES 3.1 minimum.
  need("GL_MAX_COMPUTE_WORK_GROUP_COUNT[0]", caps_.max_group_count[0], 65535);
  need("GL_MAX_COMPUTE_WORK_GROUP_COUNT[1]", caps_.max_group_count[1], 65535);
  need("GL_MAX_COMPUTE_WORK_GROUP_COUNT[2]", caps_.max_group_count[2], 64);
  if (bad.empty()) return Status::ok();
  return Status::error("GLES device '" + caps_.gl_renderer + "' lacks what the compute kernels need: " + bad);
}

Result<std::unique_ptr<GlesContext>> GlesContext::create() {
  using R = Result<std::unique_ptr<GlesContext>>;
  std::unique_ptr<GlesContext> c(new GlesContext());
  std::string tried;
  bool any_display = false;  // a display initialised (so the failure is about GLES 3.1, not EGL)
  auto note = [&](const std::string& what, const std::string& why) {
    tried += (tried.empty() ? "" : "; ") + what + ": " + why;
  };
  auto try_display = [&](EGLDisplay dpy, const std::string& name, bool software_device) -> bool {
    if (dpy == EGL_NO_DISPLAY) {
      note(name, "no display (" + egl_error() + ")");
      return false;
    }
    EGLint major = 0, minor = 0;
    if (!eglInitialize(dpy, &major, &minor)) {
      note(name, "eglInitialize failed (" + egl_error() + ")");
      return false;
    }
    any_display = true;
    Status s = c->init_context(dpy, name, software_device);
    if (s) return true;
    note(name, s.message());
    return false;
  };

  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);  // null without EGL_EXT_client_extensions
  auto get_platform_display = proc<PFNEGLGETPLATFORMDISPLAYEXTPROC>("eglGetPlatformDisplayEXT");
  auto query_devices = proc<PFNEGLQUERYDEVICESEXTPROC>("eglQueryDevicesEXT");
  auto query_device_string = proc<PFNEGLQUERYDEVICESTRINGEXTPROC>("eglQueryDeviceStringEXT");

  // 1. EGL_EXT_platform_device: hardware devices first, Mesa's software device last (or LEWAM_GLES_DEVICE).
  if (has_word(client, "EGL_EXT_platform_device") && get_platform_display && query_devices) {
    EGLDeviceEXT devices[32];
    EGLint n = 0;
    if (!query_devices(32, devices, &n)) n = 0;
    if (n == 0) note("EGL_EXT_platform_device", "eglQueryDevicesEXT lists no device");
    std::vector<int> order;
    std::vector<bool> soft(static_cast<size_t>(n), false);
    for (EGLint i = 0; i < n; ++i) {
      const char* de = query_device_string ? query_device_string(devices[i], EGL_EXTENSIONS) : nullptr;
      soft[static_cast<size_t>(i)] = has_word(de, "EGL_MESA_device_software");
    }
    if (const char* pick = std::getenv("LEWAM_GLES_DEVICE"); pick && *pick) {
      char* end = nullptr;
      const long idx = std::strtol(pick, &end, 10);
      if (*end != '\0' || idx < 0 || idx >= n)
        return R::failure("LEWAM_GLES_DEVICE = '" + std::string(pick) + "', expected a device index in [0, " +
                          std::to_string(n) + ") (eglQueryDevicesEXT lists " + std::to_string(n) + ")");
      order.push_back(static_cast<int>(idx));
    } else {
      for (EGLint i = 0; i < n; ++i)
        if (!soft[static_cast<size_t>(i)]) order.push_back(i);
      for (EGLint i = 0; i < n; ++i)
        if (soft[static_cast<size_t>(i)]) order.push_back(i);
    }
    for (int i : order) {
      const std::string name = "EGL device " + std::to_string(i) + (soft[static_cast<size_t>(i)] ? " (software)" : "") +
                               " via EGL_EXT_platform_device";
      EGLDisplay dpy = get_platform_display(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr);
      if (try_display(dpy, name, soft[static_cast<size_t>(i)])) return R(std::move(c));
    }
  } else {
    note("EGL_EXT_platform_device", "not offered by the EGL client");
  }
  // 2. EGL_MESA_platform_surfaceless
  if (has_word(client, "EGL_MESA_platform_surfaceless") && get_platform_display) {
    EGLDisplay dpy = get_platform_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
    if (try_display(dpy, "EGL_MESA_platform_surfaceless", false)) return R(std::move(c));
  } else {
    note("EGL_MESA_platform_surfaceless", "not offered by the EGL client");
  }
  // 3. the default display
  if (try_display(eglGetDisplay(EGL_DEFAULT_DISPLAY), "eglGetDisplay(EGL_DEFAULT_DISPLAY)", false))
    return R(std::move(c));
  if (!any_display) return R::failure("GLES backend: no EGL display (tried " + tried + ")");
  return R::failure("GLES backend: no OpenGL ES 3.1 context without a surface on any EGL display (tried " + tried +
                    ")");
}

namespace {

// A context of OpenGL ES 3.1 (robust where EGL_EXT_create_context_robustness is offered, else plain), current
// without a surface.
Result<EGLContext> create_current_context(EGLDisplay dpy, const char* dexts, bool egl15) {
  using R = Result<EGLContext>;
  if (!has_word(dexts, "EGL_KHR_surfaceless_context"))
    return R::failure("no EGL_KHR_surfaceless_context (a context without a surface)");
  if (!eglBindAPI(EGL_OPENGL_ES_API)) return R::failure("eglBindAPI(EGL_OPENGL_ES_API) failed (" + egl_error() + ")");
  const bool create_ctx = egl15 || has_word(dexts, "EGL_KHR_create_context");
  EGLConfig config = nullptr;  // EGL_NO_CONFIG_KHR
  if (!has_word(dexts, "EGL_KHR_no_config_context") && !has_word(dexts, "EGL_MESA_configless_context")) {
    const EGLint want[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_ES3_BIT, EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_NONE};
    EGLint count = 0;
    if (!eglChooseConfig(dpy, want, &config, 1, &count) || count < 1)
      return R::failure("no EGL config with EGL_OPENGL_ES3_BIT and no EGL_KHR_no_config_context");
  }
  const bool robust = has_word(dexts, "EGL_EXT_create_context_robustness");
  auto create = [&](bool with_robust) {
    std::vector<EGLint> attrs;
    if (create_ctx) {
      attrs.insert(attrs.end(), {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 1});
    } else {
      attrs.insert(attrs.end(), {EGL_CONTEXT_CLIENT_VERSION, 3});
    }
    if (with_robust)
      attrs.insert(attrs.end(), {EGL_CONTEXT_OPENGL_RESET_NOTIFICATION_STRATEGY_EXT, EGL_LOSE_CONTEXT_ON_RESET_EXT});
    attrs.push_back(EGL_NONE);
    return eglCreateContext(dpy, config, EGL_NO_CONTEXT, attrs.data());
  };
  EGLContext ctx = create(robust);
  if (ctx == EGL_NO_CONTEXT && robust) ctx = create(false);
  if (ctx == EGL_NO_CONTEXT) return R::failure("eglCreateContext(OpenGL ES 3.1) failed (" + egl_error() + ")");
  if (!eglMakeCurrent(dpy, EGL_NO_SURFACE, EGL_NO_SURFACE, ctx)) {
    const std::string e = egl_error();
    eglDestroyContext(dpy, ctx);
    return R::failure("eglMakeCurrent without a surface failed (" + e + ")");
  }
  return ctx;
}

// The current context's extension list and compute limits.
void query_limits(Capabilities& caps) {
  GLint n = 0;
  glGetIntegerv(GL_NUM_EXTENSIONS, &n);
  for (GLint i = 0; i < n; ++i) {
    const GLubyte* e = glGetStringi(GL_EXTENSIONS, static_cast<GLuint>(i));
    if (!e) continue;
    if (!caps.extensions.empty()) caps.extensions += ' ';
    caps.extensions += reinterpret_cast<const char*>(e);
  }
  GLint64 v64 = 0;
  glGetInteger64v(GL_MAX_SHADER_STORAGE_BLOCK_SIZE, &v64);
  caps.max_ssbo_bytes = v64;
  GLint v = 0;
  glGetIntegerv(GL_MAX_COMPUTE_SHARED_MEMORY_SIZE, &v);
  caps.max_shared_bytes = v;
  glGetIntegerv(GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS, &caps.max_invocations);
  for (GLuint i = 0; i < 3; ++i) {
    glGetIntegeri_v(GL_MAX_COMPUTE_WORK_GROUP_SIZE, i, &caps.max_group_size[i]);
    glGetIntegeri_v(GL_MAX_COMPUTE_WORK_GROUP_COUNT, i, &caps.max_group_count[i]);
  }
  glGetIntegerv(GL_MAX_COMPUTE_SHADER_STORAGE_BLOCKS, &caps.max_compute_ssbo_blocks);
  glGetIntegerv(GL_MAX_SHADER_STORAGE_BUFFER_BINDINGS, &caps.max_ssbo_bindings);
}

// The optional entry points: the disjoint timer queries (GPU stage timings) and the reset status (a lost context
// is reported instead of hanging).
GlExt load_extensions(Capabilities& caps) {
  const char* exts = caps.extensions.c_str();
  GlExt ext;
  if (has_word(exts, "GL_EXT_disjoint_timer_query")) {
    ext.gen_queries = proc<decltype(ext.gen_queries)>("glGenQueriesEXT");
    ext.delete_queries = proc<decltype(ext.delete_queries)>("glDeleteQueriesEXT");
    ext.begin_query = proc<decltype(ext.begin_query)>("glBeginQueryEXT");
    ext.end_query = proc<decltype(ext.end_query)>("glEndQueryEXT");
    ext.get_query_objectui64v = proc<decltype(ext.get_query_objectui64v)>("glGetQueryObjectui64vEXT");
    ext.get_query_objectuiv = proc<decltype(ext.get_query_objectuiv)>("glGetQueryObjectuivEXT");
    ext.query_counter = proc<decltype(ext.query_counter)>("glQueryCounterEXT");
    ext.get_queryiv = proc<decltype(ext.get_queryiv)>("glGetQueryivEXT");
    caps.timer_query = ext.gen_queries && ext.delete_queries && ext.begin_query && ext.end_query &&
                       ext.get_query_objectui64v && ext.get_query_objectuiv && ext.query_counter && ext.get_queryiv;
    if (caps.timer_query) {
      GLint bits = 0;
      ext.get_queryiv(GL_TIMESTAMP_EXT, GL_QUERY_COUNTER_BITS_EXT, &bits);
      caps.timestamp_bits = bits;
    }
  }
  if (caps.gles_major > 3 || caps.gles_minor >= 2)
    ext.get_graphics_reset_status = proc<decltype(ext.get_graphics_reset_status)>("glGetGraphicsResetStatus");
  if (!ext.get_graphics_reset_status && has_word(exts, "GL_KHR_robustness"))
    ext.get_graphics_reset_status = proc<decltype(ext.get_graphics_reset_status)>("glGetGraphicsResetStatusKHR");
  if (!ext.get_graphics_reset_status && has_word(exts, "GL_EXT_robustness"))
    ext.get_graphics_reset_status = proc<decltype(ext.get_graphics_reset_status)>("glGetGraphicsResetStatusEXT");
  caps.robustness = ext.get_graphics_reset_status != nullptr;
  if (caps.robustness) {
    GLint strategy = 0;
    glGetIntegerv(GL_RESET_NOTIFICATION_STRATEGY_KHR, &strategy);
    caps.reset_notification = strategy == GL_LOSE_CONTEXT_ON_RESET_KHR;
  }
  return ext;
}

}  // namespace

Status GlesContext::init_context(EGLDisplay dpy, const std::string& display_name, bool software_device) {
  const char* dexts = eglQueryString(dpy, EGL_EXTENSIONS);
  const char* ver = eglQueryString(dpy, EGL_VERSION);
  int emaj = 0, emin = 0;
  if (ver) std::sscanf(ver, "%d.%d", &emaj, &emin);
  auto made = create_current_context(dpy, dexts, emaj > 1 || (emaj == 1 && emin >= 5));
  if (!made) return made.status();
  const EGLContext ctx = *made;
  Capabilities caps;
  caps.display = display_name;
  caps.egl_vendor = eglQueryString(dpy, EGL_VENDOR) ? eglQueryString(dpy, EGL_VENDOR) : "";
  caps.egl_version = ver ? ver : "";
  caps.gl_version = gl_string(GL_VERSION);
  caps.gl_renderer = gl_string(GL_RENDERER);
  caps.gl_vendor = gl_string(GL_VENDOR);
  caps.glsl_version = gl_string(GL_SHADING_LANGUAGE_VERSION);
  if (!parse_gles_version(caps.gl_version, caps.gles_major, caps.gles_minor) || caps.gles_major < 3 ||
      (caps.gles_major == 3 && caps.gles_minor < 1)) {
    eglMakeCurrent(dpy, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    eglDestroyContext(dpy, ctx);
    return Status::error("the context is '" + caps.gl_version + "' (" + caps.gl_renderer +
                         "), not OpenGL ES 3.1 or newer");
  }
  query_limits(caps);
  const GlExt ext = load_extensions(caps);
  while (glGetError() != GL_NO_ERROR) {
  }
  caps.software = software_device || is_software_renderer(caps.gl_renderer);
  eglMakeCurrent(dpy, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  dpy_ = dpy;
  ctx_ = ctx;
  caps_ = std::move(caps);
  ext_ = ext;
  return Status::ok();
}

GlesContext::~GlesContext() {
  if (ctx_ == EGL_NO_CONTEXT) return;
  if (eglGetCurrentContext() == ctx_) eglMakeCurrent(dpy_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  // The display is not terminated: another context of this process (a second backend) may share it, and
  // eglTerminate would destroy that one too. EGL frees the display's resources at process exit.
  eglDestroyContext(dpy_, ctx_);
}

bool GlesContext::acquire() noexcept {
  if (eglGetCurrentContext() == ctx_) return true;
  return eglMakeCurrent(dpy_, EGL_NO_SURFACE, EGL_NO_SURFACE, ctx_) == EGL_TRUE;
}

void GlesContext::release() noexcept {
  if (eglGetCurrentContext() == ctx_) eglMakeCurrent(dpy_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
}

}  // namespace lewam::model::gles
