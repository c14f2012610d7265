// The GLES backend's error paths and device reporting: a shader that fails to compile (its info log in the error),
// buffers beyond the device limit and GL_OUT_OF_MEMORY, a lost context, no EGL display and no GLES 3.1 (the last
// two in their own ctest runs with an environment that provokes them: LEWAM_GLES_EXPECT says which), capabilities,
// the hardware probe, and a context used from two threads.
#include <gtest/gtest.h>
#include <sys/resource.h>

#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include "gles/gles_backend.h"
#include "gles_test_util.h"
#include "lewam/exporter/export.h"
#include "backend.h"
#include "lewam/policy.h"

namespace {

using lewam::Status;
using lewam::WeightDtype;
using lewam::model::Buf;
using lewam::model::Epi;
using lewam::model::TensorRef;
using lewam::model::View;
namespace gles = lewam::model::gles;
namespace gt = lewam::gles_test;

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

std::string expectation() {
  const char* e = std::getenv("LEWAM_GLES_EXPECT");
  return e ? e : "";
}

class GlesErrors : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!expectation().empty()) GTEST_SKIP() << "this run provokes " << expectation();
    model_ = gt::tiny_model(WeightDtype::bf16);
    ASSERT_TRUE(model_.file);
  }
  std::unique_ptr<gles::GlesBackend> make(const gles::TestHooks& hooks = {}) {
    auto g = gles::create(model_.file->config(), *model_.file, {}, hooks);
    EXPECT_TRUE(g.is_ok()) << g.message();
    return g.is_ok() ? std::move(g.value()) : nullptr;
  }
  gt::Model model_;
};

TEST_F(GlesErrors, BrokenShaderReportsItsInfoLog) {
  auto g = make();
  ASSERT_TRUE(g);
  const Status ok = g->compile_kernel_for_test("fine_kernel", "layout(local_size_x = 1) in;\nvoid main() {}\n");
  EXPECT_TRUE(ok.is_ok()) << ok.message();
  const Status bad = g->compile_kernel_for_test(
      "broken_kernel", "layout(local_size_x = 1) in;\nvoid main() { lewam_undeclared_value = 1.0; }\n");
  ASSERT_FALSE(bad.is_ok());
  std::printf("%s\n", bad.message().c_str());
  EXPECT_TRUE(contains(bad.message(), "compute shader 'broken_kernel' failed to compile")) << bad.message();
  EXPECT_TRUE(contains(bad.message(), "lewam_undeclared_value")) << "the driver's info log: " << bad.message();
}

TEST_F(GlesErrors, BufferBeyondTheDeviceLimitIsOutOfGpuMemory) {
  gles::TestHooks hooks;
  hooks.max_buffer_bytes = 4096;  // a device whose largest storage buffer is 4 KiB
  auto r = gles::create(model_.file->config(), *model_.file, {}, hooks);
  ASSERT_FALSE(r.is_ok());
  std::printf("%s\n", r.message().c_str());
  EXPECT_TRUE(contains(r.message(), "out of GPU memory")) << r.message();
  EXPECT_TRUE(contains(r.message(), "GL_MAX_SHADER_STORAGE_BLOCK_SIZE = 4096")) << r.message();
  auto g = make();
  ASSERT_TRUE(g);
  const Status s = g->allocate_buffer_for_test("a 1 TiB buffer", int64_t{1} << 40);
  ASSERT_FALSE(s.is_ok());
  EXPECT_TRUE(contains(s.message(), "out of GPU memory: a 1 TiB buffer needs 1099511627776 bytes")) << s.message();
  EXPECT_TRUE(g->allocate_buffer_for_test("a 1 MiB buffer", 1 << 20).is_ok());
}

TEST_F(GlesErrors, GlOutOfMemoryIsReported) {
  auto g = make();
  ASSERT_TRUE(g);
  if (!g->capabilities().software) GTEST_SKIP() << "a hardware GPU's memory is not bounded by the address space";
  // llvmpipe keeps buffers in host memory: with the address space capped just above what the process maps,
  // glBufferData of a buffer within the device limit fails with GL_OUT_OF_MEMORY.
  const int64_t bytes = std::min<int64_t>(g->capabilities().max_ssbo_bytes, int64_t{96} << 20);
  long pages = 0;
  if (FILE* f = std::fopen("/proc/self/statm", "r")) {
    if (std::fscanf(f, "%ld", &pages) != 1) pages = 0;
    std::fclose(f);
  }
  ASSERT_GT(pages, 0);
  rlimit old{};
  ASSERT_EQ(getrlimit(RLIMIT_AS, &old), 0);
  rlimit capped = old;
  capped.rlim_cur = static_cast<rlim_t>(pages) * 4096 + (rlim_t{16} << 20);
  ASSERT_EQ(setrlimit(RLIMIT_AS, &capped), 0);
  const Status s = g->allocate_buffer_for_test("a 96 MiB buffer", bytes);
  setrlimit(RLIMIT_AS, &old);
  ASSERT_FALSE(s.is_ok());
  std::printf("%s\n", s.message().c_str());
  EXPECT_TRUE(contains(s.message(), "failed with GL_OUT_OF_MEMORY")) << s.message();
}

TEST_F(GlesErrors, LostContextFailsSyncAndDownloadAndStopsTheOps) {
  auto g = make();
  ASSERT_TRUE(g);
  const auto& cfg = model_.file->config();
  const size_t H = cfg.predictor.horizon, A = cfg.predictor.action_dim;
  std::vector<float> x(H * A, 1.0f), back(H * A, 0.0f);
  g->upload(View{Buf::act_x, 0, A}, x.data(), H, A);
  ASSERT_TRUE(g->sync()) << g->failure();
  EXPECT_EQ(g->failure(), "");
  g->simulate_context_reset();
  g->axpy(View{Buf::act_x, 0, A}, View{Buf::act_v, 0, A}, H * A, 0.5f);
  EXPECT_FALSE(g->sync());
  std::printf("%s\n", g->failure().c_str());
  EXPECT_TRUE(contains(g->failure(), "GPU context lost at sync")) << g->failure();
  EXPECT_TRUE(contains(g->failure(), "GL_UNKNOWN_CONTEXT_RESET")) << g->failure();
  // every later op is a no-op and every later wait fails with the first reason
  g->linear(View{Buf::act_x, 0, A}, H, TensorRef{model_.file->find("aproj.fc1.w"), 0}, TensorRef{}, Epi::store, View{},
            View{Buf::act_mlp, 0, 4 * cfg.predictor.token_dim});
  EXPECT_FALSE(g->download(back.data(), View{Buf::act_x, 0, A}, H, A));
  EXPECT_TRUE(contains(g->failure(), "GPU context lost at sync")) << g->failure();
}

TEST_F(GlesErrors, PolicyReportsALostContextAsBackendFailed) {
  // The reset hook through the environment reaches a backend the policy owns: the inference reports
  // backend_failed and says why (lewam-run then holds and stops as for any inference failure).
  const std::string path = gt::temp_path("policy.lwm");
  {
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 1);
    ASSERT_TRUE(lewam::exporter::export_model(ck, path, {}).is_ok());
  }
  ::setenv("LEWAM_GLES_TEST_RESET_AFTER", "2", 1);
  lewam::PolicyOptions po;
  po.backend = lewam::model::BackendKind::gles;
  auto p = lewam::Policy::create(path, po);
  ::unsetenv("LEWAM_GLES_TEST_RESET_AFTER");
  std::remove(path.c_str());
  ASSERT_TRUE(p.is_ok()) << p.message();
  auto& pol = *p.value();
  const int H = pol.horizon(), A = pol.action_dim();
  std::vector<uint8_t> img(64 * 48 * 3, 128);
  const lewam::ImageView im{img.data(), 64, 48, 64 * 3};
  std::vector<float> out(static_cast<size_t>(H * A));
  lewam::InferStatus s = lewam::InferStatus::ok;
  for (int i = 0; i < 40 && s == lewam::InferStatus::ok; ++i) s = pol.infer(im, im, im, 0, nullptr, out.data());
  EXPECT_EQ(s, lewam::InferStatus::backend_failed);
  EXPECT_TRUE(contains(pol.backend_failure(), "GPU context lost")) << pol.backend_failure();
  EXPECT_EQ(pol.infer(im, im, im, 0, nullptr, out.data()), lewam::InferStatus::backend_failed);
}

TEST_F(GlesErrors, CapabilitiesAreCheckedAndReported) {
  auto g = make();
  ASSERT_TRUE(g);
  const auto& c = g->capabilities();
  std::printf("%s\n", c.summary().c_str());
  // the GLES 3.1 minimums the kernels are written against
  EXPECT_GE(c.gles_major * 10 + c.gles_minor, 31);
  EXPECT_GE(c.max_ssbo_bytes, int64_t{1} << 27);
  EXPECT_GE(c.max_shared_bytes, 16384);
  EXPECT_GE(c.max_invocations, 128);
  EXPECT_GE(c.max_compute_ssbo_blocks, 4);
  EXPECT_FALSE(c.gl_renderer.empty());
  EXPECT_TRUE(contains(c.summary(), c.gl_renderer));
  EXPECT_TRUE(contains(g->name(), c.gl_renderer)) << g->name();
  EXPECT_GT(g->memory_bytes(), 0u);
}

TEST_F(GlesErrors, HardwareProbeAgreesWithTheRenderer) {
  auto g = make();
  ASSERT_TRUE(g);
  EXPECT_EQ(lewam::model::gles_hardware_gpu_available(), !g->capabilities().software) << g->capabilities().gl_renderer;
  if (lewam::model::gles::is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)")) SUCCEED();
  EXPECT_TRUE(gles::is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)"));
  EXPECT_FALSE(gles::is_software_renderer("NVIDIA H100 PCIe/PCIe/SSE2"));
  EXPECT_FALSE(gles::is_software_renderer("Mali-G610"));
}

// The GPU times leave through the Policy: every stage the graph announced has its time, the Euler steps one each,
// the conditioning only when the task changed, the world model's pass in its own stage; the CPU has none.
TEST_F(GlesErrors, PolicyGivesTheGpuTimePerStage) {
  using lewam::Stage;
  const std::string path = gt::temp_path("gpu_timings.lwm");
  auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 4);
  ASSERT_TRUE(lewam::exporter::export_model(ck, path, {}).is_ok());
  lewam::PolicyOptions po;
  po.backend = lewam::model::BackendKind::gles;
  auto pr = lewam::Policy::create(path, po);
  po.backend = lewam::model::BackendKind::cpu;
  auto cr = lewam::Policy::create(path, po);
  std::remove(path.c_str());
  ASSERT_TRUE(pr.is_ok()) << pr.message();
  ASSERT_TRUE(cr.is_ok()) << cr.message();
  auto& pol = *pr.value();
  std::vector<uint8_t> img(80 * 60 * 3, 90);
  const lewam::ImageView im{img.data(), 80, 60, 80 * 3};
  std::vector<float> out(static_cast<size_t>(pol.horizon() * pol.action_dim()));
  for (int task : {0, 1, 0}) ASSERT_EQ(pol.infer(im, im, im, task, nullptr, out.data()), lewam::InferStatus::ok);
  const lewam::GpuStageTimings t = pol.gpu_stage_timings();
  if (std::string(t.method) == "off") GTEST_SKIP() << "no timer queries on this driver";
  ASSERT_TRUE(t.valid) << t.method;
  std::printf("GPU time per stage (%s):", t.method);
  for (size_t s = 0; s < lewam::kStages; ++s)
    std::printf(" %s %lld ns", lewam::to_string(static_cast<Stage>(s)), static_cast<long long>(t.stage_ns[s]));
  std::printf("\n");
  const int steps = static_cast<int>(pol.config().schedule.steps);
  EXPECT_EQ(t.steps, steps);
  for (Stage s : {Stage::preprocess, Stage::encoder, Stage::adafuse, Stage::vision_proj, Stage::conditioning,
                  Stage::prefill, Stage::steps})
    EXPECT_GT(t.at(s), 0) << lewam::to_string(s);
  EXPECT_EQ(t.at(Stage::future), 0);
  int64_t step_sum = 0, stage_sum = 0;
  for (int k = 0; k < steps; ++k) {
    EXPECT_GT(t.step_ns[k], 0) << "step " << k;
    step_sum += t.step_ns[k];
  }
  for (int64_t v : t.stage_ns) stage_sum += v;
  EXPECT_EQ(step_sum, t.at(Stage::steps));
  EXPECT_EQ(stage_sum, t.total_ns);

  // the same task again: its modulations are cached, no conditioning runs
  ASSERT_EQ(pol.infer(im, im, im, 0, nullptr, out.data()), lewam::InferStatus::ok);
  const lewam::GpuStageTimings same = pol.gpu_stage_timings();
  ASSERT_TRUE(same.valid);
  EXPECT_EQ(same.at(Stage::conditioning), 0);
  EXPECT_GT(same.at(Stage::encoder), 0);
  if (pol.has_world_model()) {
    std::vector<float> feat(static_cast<size_t>(pol.config().predictor.context_length) * pol.config().encoder.hidden);
    ASSERT_EQ(pol.predict_future(1, feat.data()), lewam::InferStatus::ok);
    const lewam::GpuStageTimings with_future = pol.gpu_stage_timings();
    ASSERT_TRUE(with_future.valid);
    EXPECT_GT(with_future.at(Stage::future), 0);
    EXPECT_EQ(with_future.at(Stage::encoder), same.at(Stage::encoder)) << "the record of the same infer()";
    EXPECT_EQ(with_future.total_ns, same.total_ns + with_future.at(Stage::future));
  }
  EXPECT_FALSE(cr.value()->gpu_stage_timings().valid) << "the CPU backend does not time a GPU";
}

TEST_F(GlesErrors, CreatedOnOneThreadRunOnAnother) {
  auto g = make();
  ASSERT_TRUE(g);
  const auto& cfg = model_.file->config();
  const size_t H = cfg.predictor.horizon, A = cfg.predictor.action_dim;
  std::vector<float> x(H * A, 2.0f), v(H * A, 1.0f), back(H * A, 0.0f);
  for (int round = 0; round < 2; ++round) {
    bool ok = false;
    std::thread t([&] {
      g->upload(View{Buf::act_x, 0, A}, x.data(), H, A);
      g->upload(View{Buf::act_v, 0, A}, v.data(), H, A);
      g->axpy(View{Buf::act_x, 0, A}, View{Buf::act_v, 0, A}, H * A, 0.5f);
      ok = g->download(back.data(), View{Buf::act_x, 0, A}, H, A);
    });
    t.join();
    ASSERT_TRUE(ok) << g->failure();
    for (float f : back) ASSERT_EQ(f, 2.5f);
    ASSERT_TRUE(g->download(back.data(), View{Buf::act_x, 0, A}, H, A)) << g->failure();  // and back on this one
  }
}

// ---- provoked environments (ctest runs these with LEWAM_GLES_EXPECT and the variables that cause it) ----

TEST(GlesEnvironment, NoEglDisplay) {
  if (expectation() != "no_display") GTEST_SKIP() << "run by gles.env.no_egl_display";
  auto model = gt::tiny_model(WeightDtype::f32);
  ASSERT_TRUE(model.file);
  auto r = gles::create(model.file->config(), *model.file, {});
  ASSERT_FALSE(r.is_ok());
  std::printf("%s\n", r.message().c_str());
  EXPECT_TRUE(contains(r.message(), "GLES backend: no EGL display")) << r.message();
  EXPECT_FALSE(lewam::model::gles_hardware_gpu_available());
  // the policy refuses the explicit choice and names the cause; automatic falls back to the CPU
  const std::string path = gt::temp_path("nodisplay.lwm");
  auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 1);
  ASSERT_TRUE(lewam::exporter::export_model(ck, path, {}).is_ok());
  lewam::PolicyOptions po;
  po.backend = lewam::model::BackendKind::gles;
  auto p = lewam::Policy::create(path, po);
  EXPECT_FALSE(p.is_ok());
  EXPECT_TRUE(contains(p.message(), "no EGL display")) << p.message();
  po.backend = lewam::model::BackendKind::automatic;
  auto q = lewam::Policy::create(path, po);
  std::remove(path.c_str());
  ASSERT_TRUE(q.is_ok()) << q.message();
  EXPECT_TRUE(contains(q.value()->backend_name(), "cpu")) << q.value()->backend_name();
}

TEST(GlesEnvironment, NoGles31) {
  if (expectation() != "no_gles31") GTEST_SKIP() << "run by gles.env.no_gles31";
  auto model = gt::tiny_model(WeightDtype::f32);
  ASSERT_TRUE(model.file);
  auto r = gles::create(model.file->config(), *model.file, {});
  if (r.is_ok() && !contains(r.value()->capabilities().gl_vendor + r.value()->capabilities().gl_version, "Mesa"))
    GTEST_SKIP() << "MESA_GLES_VERSION_OVERRIDE only limits Mesa drivers";
  ASSERT_FALSE(r.is_ok());
  std::printf("%s\n", r.message().c_str());
  EXPECT_TRUE(contains(r.message(), "no OpenGL ES 3.1 context")) << r.message();
}

}  // namespace
