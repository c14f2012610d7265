// Policy behaviour on a tiny synthetic model: repeated calls allocate nothing, bad inputs are refused with the right
// status, results do not depend on the thread count or on the task-modulation cache, capture does not change results,
// and create() refuses a file whose arena size disagrees with plan_arena().
// The replacement operators below forward to malloc/free by design.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"

#include <gtest/gtest.h>

#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <new>
#include <random>
#include <string>
#include <vector>

#include "lewam/exporter/export.h"
#include "lewam/format/weight_file.h"
#include "lewam/model/arena_plan.h"
#include "lewam/policy.h"

// ---- allocation counting: every operator new and (outside sanitizers) every malloc family call ----
namespace {
std::atomic<bool> g_counting{false};
std::atomic<long> g_allocs{0};
inline void note_alloc() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocs.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

void* operator new(size_t n) {
  note_alloc();
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](size_t n) {
  note_alloc();
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new(size_t n, const std::nothrow_t&) noexcept {
  note_alloc();
  return std::malloc(n ? n : 1);
}
void* operator new[](size_t n, const std::nothrow_t&) noexcept {
  note_alloc();
  return std::malloc(n ? n : 1);
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, size_t) noexcept { std::free(p); }
void operator delete[](void* p, size_t) noexcept { std::free(p); }

#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__) && defined(__GLIBC__)
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void* malloc(size_t n) {
  note_alloc();
  return __libc_malloc(n);
}
void* calloc(size_t a, size_t b) {
  note_alloc();
  return __libc_calloc(a, b);
}
void* realloc(void* p, size_t n) {
  note_alloc();
  return __libc_realloc(p, n);
}
void* aligned_alloc(size_t al, size_t n) {
  note_alloc();
  return __libc_memalign(al, n);
}
}
#define LEWAM_COUNTS_MALLOC 1
#endif

namespace {

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "lewam_policy_test_" + std::to_string(::getpid()) + "_" + name;
}

const std::string& tiny_model(lewam::WeightDtype dtype) {
  static std::string paths[2];
  std::string& p = paths[static_cast<int>(dtype)];
  if (p.empty()) {
    p = temp_path(dtype == lewam::WeightDtype::bf16 ? "tiny_bf16.lwm" : "tiny_f32.lwm");
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 7);
    lewam::exporter::ExportOptions opt;
    opt.dtype = dtype;
    auto r = lewam::exporter::export_model(ck, p, opt);
    EXPECT_TRUE(r.is_ok()) << r.message();
  }
  return p;
}

struct Images {
  std::vector<uint8_t> head, left, right;
  int w = 320, h = 240;
  explicit Images(uint32_t seed, int width = 320, int height = 240) : w(width), h(height) {
    std::mt19937 g(seed);
    for (auto* v : {&head, &left, &right}) {
      v->resize(static_cast<size_t>(w * h * 3));
      for (auto& b : *v) b = static_cast<uint8_t>(g() & 0xff);
    }
  }
  lewam::ImageView view(const std::vector<uint8_t>& v) const { return {v.data(), w, h, 3 * w}; }
};

std::vector<float> noise_for(const lewam::Policy& p, uint32_t seed) {
  std::mt19937 g(seed);
  std::normal_distribution<float> d;
  std::vector<float> n(static_cast<size_t>(p.horizon() * p.action_dim()));
  for (auto& x : n) x = d(g);
  return n;
}

std::unique_ptr<lewam::Policy> make_policy(lewam::WeightDtype dt, int threads = 2) {
  lewam::PolicyOptions o;
  o.threads = threads;
  auto r = lewam::Policy::create(tiny_model(dt), o);
  EXPECT_TRUE(r.is_ok()) << r.message();
  return r.is_ok() ? std::move(r.value()) : nullptr;
}

}  // namespace

TEST(Policy, InferAllocatesNothing) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    auto p = make_policy(dt);
    ASSERT_TRUE(p);
    Images im(1);
    const auto noise = noise_for(*p, 2);
    std::vector<float> out(static_cast<size_t>(p->horizon() * p->action_dim()));
    // first call outside the window too: nothing is lazily allocated on the first call either
    g_allocs = 0;
    g_counting = true;
    for (int rep = 0; rep < 3; ++rep) {
      const float* n = rep % 2 ? nullptr : noise.data();
      const auto st = p->infer(im.view(im.head), im.view(im.left), im.view(im.right), rep % 3, n, out.data());
      EXPECT_EQ(st, lewam::InferStatus::ok);
    }
    g_counting = false;
    EXPECT_EQ(g_allocs.load(), 0) << "heap allocations inside infer()";
#if defined(LEWAM_COUNTS_MALLOC)
    // The counter itself works (malloc is counted in this build).
    g_allocs = 0;
    g_counting = true;
    void* volatile q = std::malloc(16);
    g_counting = false;
    std::free(q);
    EXPECT_EQ(g_allocs.load(), 1);
#endif
  }
}

TEST(Policy, BadInputsAreRefused) {
  auto p = make_policy(lewam::WeightDtype::f32);
  ASSERT_TRUE(p);
  Images im(3);
  std::vector<float> out(static_cast<size_t>(p->horizon() * p->action_dim()));
  const auto good = im.view(im.head);
  auto run = [&](lewam::ImageView h, int task) { return p->infer(h, im.view(im.left), im.view(im.right), task, nullptr, out.data()); };
  Images wide(4, 320, 200);  // 16:10
  EXPECT_EQ(run(wide.view(wide.head), 0), lewam::InferStatus::bad_image);
  lewam::ImageView null_data = good;
  null_data.data = nullptr;
  EXPECT_EQ(run(null_data, 0), lewam::InferStatus::bad_image);
  lewam::ImageView short_stride = good;
  short_stride.stride_bytes = 3 * good.width - 1;
  EXPECT_EQ(run(short_stride, 0), lewam::InferStatus::bad_image);
  lewam::ImageView zero = good;
  zero.width = zero.height = 0;
  EXPECT_EQ(run(zero, 0), lewam::InferStatus::bad_image);
  lewam::ImageView huge = good;
  huge.width = 8000;
  huge.height = 6000;
  EXPECT_EQ(run(huge, 0), lewam::InferStatus::bad_image);
  EXPECT_EQ(p->infer(good, good, good, 0, nullptr, nullptr), lewam::InferStatus::bad_image);
  const int nt = static_cast<int>(p->config().predictor.num_tasks);
  EXPECT_EQ(run(good, nt), lewam::InferStatus::bad_task);
  EXPECT_EQ(run(good, -1), lewam::InferStatus::bad_task);
  // a valid call still works afterwards, also with a padded stride and another 4:3 size
  EXPECT_EQ(run(good, nt - 1), lewam::InferStatus::ok);
  Images small(5, 160, 120);
  std::vector<uint8_t> padded(static_cast<size_t>((160 * 3 + 16) * 120));
  for (int y = 0; y < 120; ++y) std::memcpy(&padded[static_cast<size_t>(y * (160 * 3 + 16))], &small.head[static_cast<size_t>(y * 480)], 480);
  lewam::ImageView pv{padded.data(), 160, 120, 160 * 3 + 16};
  std::vector<float> a(out.size()), b(out.size());
  const auto noise = noise_for(*p, 9);
  EXPECT_EQ(p->infer(pv, small.view(small.left), small.view(small.right), 0, noise.data(), a.data()), lewam::InferStatus::ok);
  EXPECT_EQ(p->infer(small.view(small.head), small.view(small.left), small.view(small.right), 0, noise.data(), b.data()),
            lewam::InferStatus::ok);
  EXPECT_EQ(a, b) << "stride padding changed the result";
}

TEST(Policy, DeterministicAcrossThreadsTasksAndCapture) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    auto p1 = make_policy(dt, 1);
    setenv("LEWAM_MIN_PARALLEL_WORK", "0", 1);  // every region on the pool, so the partitioning is exercised
    auto p2 = make_policy(dt, 3);
    unsetenv("LEWAM_MIN_PARALLEL_WORK");
    ASSERT_TRUE(p1 && p2);
    Images im(6);
    const auto noise = noise_for(*p1, 10);
    const size_t n = static_cast<size_t>(p1->horizon() * p1->action_dim());
    std::vector<float> a(n), b(n), c(n), d(n), e(n);
    auto run = [&](lewam::Policy& p, int task, float* out, lewam::StageCapture* cap = nullptr) {
      return p.infer(im.view(im.head), im.view(im.left), im.view(im.right), task, noise.data(), out, cap);
    };
    ASSERT_EQ(run(*p1, 1, a.data()), lewam::InferStatus::ok);
    ASSERT_EQ(run(*p2, 1, b.data()), lewam::InferStatus::ok);
    EXPECT_EQ(a, b) << "thread count changed the result";
    if (dt == lewam::WeightDtype::bf16) continue;  // the rest does not depend on the weight dtype
    ASSERT_EQ(run(*p1, 2, c.data()), lewam::InferStatus::ok);
    EXPECT_NE(a, c) << "task id has no effect";
    const auto& cfg = p1->config();
    const size_t S = cfg.encoder.image_size, g = S / cfg.encoder.patch_size, Pe = g * g, E = cfg.encoder.hidden;
    std::vector<float> enc_in(3 * S * S), layers(cfg.encoder.layers * Pe * E), fused(Pe * E),
        vt(cfg.predictor.context_length * cfg.predictor.token_dim), v0(n), xn(n);
    lewam::StageCapture cap;
    cap.encoder_input = enc_in.data();
    cap.encoder_layers = layers.data();
    cap.fused = fused.data();
    cap.vision_tokens = vt.data();
    cap.first_velocity = v0.data();
    cap.normalized_actions = xn.data();
    ASSERT_EQ(run(*p1, 1, d.data(), &cap), lewam::InferStatus::ok);  // task switches back: modulations recomputed
    EXPECT_EQ(a, d) << "task cache or capture changed the result";
    bool any_nonzero = false;
    for (float v : v0) any_nonzero = any_nonzero || v != 0.f;
    EXPECT_TRUE(any_nonzero);
    for (float v : enc_in) ASSERT_TRUE(v >= -1.f && v <= 1.f);
    // built-in generator: reseeding reproduces, another seed differs
    p1->reseed_noise(5);
    ASSERT_EQ(p1->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, nullptr, a.data()), lewam::InferStatus::ok);
    p1->reseed_noise(5);
    ASSERT_EQ(p1->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, nullptr, b.data()), lewam::InferStatus::ok);
    EXPECT_EQ(a, b);
    p1->reseed_noise(6);
    ASSERT_EQ(p1->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, nullptr, e.data()), lewam::InferStatus::ok);
    EXPECT_NE(a, e);
    EXPECT_EQ(p1->arena_bytes(), lewam::model::plan_arena(p1->config()));
    EXPECT_GT(p1->last_timings().total_ns, 0);
  }
}

TEST(Policy, CreateRefusesArenaMismatchAndBadOptions) {
  const std::string& good = tiny_model(lewam::WeightDtype::f32);
  auto src = lewam::format::WeightFile::open(good);
  ASSERT_TRUE(src.is_ok()) << src.message();
  lewam::ModelConfig cfg = (*src)->config();
  cfg.arena_bytes += 64;
  const std::string bad = temp_path("arena.lwm");
  auto w = lewam::format::WeightFileWriter::create(bad, cfg);
  ASSERT_TRUE(w.is_ok()) << w.message();
  for (const auto& t : (*src)->tensors()) {
    std::vector<uint64_t> shape(t.shape, t.shape + t.ndim);
    ASSERT_TRUE((*w)->add(t.name, t.dtype, t.layout, shape, t.data, t.nbytes).is_ok());
  }
  ASSERT_TRUE((*w)->finish().is_ok());
  auto r = lewam::Policy::create(bad);
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("arena_bytes"), std::string::npos) << r.message();
  std::remove(bad.c_str());
  lewam::PolicyOptions o;
  o.threads = 0;
  EXPECT_FALSE(lewam::Policy::create(good, o).is_ok());
  EXPECT_FALSE(lewam::Policy::create(temp_path("does_not_exist.lwm")).is_ok());
}
