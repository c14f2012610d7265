// Policy behaviour on a tiny synthetic model: repeated calls allocate nothing, bad inputs are refused with the right
// status, results do not depend on the thread count or on the task-modulation cache, capture does not change results,
// and files that still carry an exporter's arena size load (the backends plan their own memory).

#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "alloc_counter.h"
#include "temp_files.h"
#include "lewam/exporter/export.h"
#include "lewam/format/weight_file.h"
#include "backend.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

// Allocation counting: tests/common/alloc_counter.h (every operator new and, outside the sanitizers, every malloc
// family call of every thread, the pool's workers included).

namespace {

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "lewam_policy_test_" + std::to_string(::getpid()) + "_" + name;
}

const std::string& tiny_model(lewam::WeightDtype dtype) {
  static std::string paths[3];
  std::string& p = paths[static_cast<int>(dtype)];
  if (p.empty()) {
    p = temp_path(dtype == lewam::WeightDtype::bf16   ? "tiny_bf16.lwm"
                  : dtype == lewam::WeightDtype::int8 ? "tiny_int8.lwm"
                                                      : "tiny_f32.lwm");
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 7);
    lewam::exporter::ExportOptions opt;
    opt.dtype = dtype;
    auto r = lewam::exporter::export_model(ck, p, opt);
    EXPECT_TRUE(r.is_ok()) << r.message();
    lewam::test::remove_at_exit(p);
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

// min_parallel_work 0 pushes every region through the pool, so the partitioning is exercised on the tiny model.
std::unique_ptr<lewam::Policy> make_policy(lewam::WeightDtype dt, int threads = 2,
                                           size_t min_parallel_work = lewam::PolicyOptions{}.min_parallel_work) {
  lewam::PolicyOptions o;
  o.backend = lewam::model::BackendKind::cpu;
  o.threads = threads;
  o.min_parallel_work = min_parallel_work;
  auto r = lewam::Policy::create(tiny_model(dt), o);
  EXPECT_TRUE(r.is_ok()) << r.message();
  return r.is_ok() ? std::move(r.value()) : nullptr;
}

}  // namespace

TEST(Policy, InferAllocatesNothing) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16, lewam::WeightDtype::int8}) {
    auto p = make_policy(dt);
    ASSERT_TRUE(p);
    Images im(1);
    const auto noise = noise_for(*p, 2);
    std::vector<float> out(static_cast<size_t>(p->horizon() * p->action_dim()));
    // first call outside the window too: nothing is lazily allocated on the first call either
    namespace alloc = lewam::test::alloc;
    alloc::Window w(alloc::Scope::all_threads);
    for (int rep = 0; rep < 3; ++rep) {
      const float* n = rep % 2 ? nullptr : noise.data();
      const auto st = p->infer(im.view(im.head), im.view(im.left), im.view(im.right), rep % 3, n, out.data());
      EXPECT_EQ(st, lewam::InferStatus::ok);
    }
    w.stop();
    EXPECT_EQ(w.count(), 0u) << "heap allocations inside infer()";
    if (alloc::counts_malloc()) {
      // The counter itself works (malloc is counted in this build).
      alloc::Window m(alloc::Scope::all_threads);
      void* volatile q = std::malloc(16);
      m.stop();
      std::free(q);
      EXPECT_EQ(m.count(), 1u);
    }
  }
}

// On the CPU (a synchronous backend) every part of an Euler step and of the encoder is timed, each is counted once:
// together they cover the steps' (the encoder's) time (the gaps between them are a few clock reads per block) and
// never exceed it. A second call starts from zero (the parts are the last call's, not a running sum).
template <class Part>
void expect_parts_cover(const int64_t* part_ns, size_t parts, int64_t whole_ns, const char* whole, int call) {
  int64_t sum = 0;
  for (size_t q = 0; q < parts; ++q) {
    EXPECT_GT(part_ns[q], 0) << lewam::to_string(static_cast<Part>(q)) << " was not timed (call " << call << ")";
    sum += part_ns[q];
  }
  EXPECT_LE(sum, whole_ns) << "a part counted twice or outside the " << whole << " (call " << call << ")";
  EXPECT_GE(static_cast<double>(sum), 0.8 * static_cast<double>(whole_ns))
      << "the parts leave much of the " << whole << " untimed (call " << call << ")";
}

TEST(Policy, EulerStepAndEncoderPartsCoverTheirStages) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16, lewam::WeightDtype::int8}) {
    auto p = make_policy(dt, 2, 0);
    ASSERT_TRUE(p);
    Images im(1);
    std::vector<float> out(static_cast<size_t>(p->horizon() * p->action_dim()));
    for (int call = 0; call < 2; ++call) {
      ASSERT_EQ(p->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, nullptr, out.data()),
                lewam::InferStatus::ok);
      const lewam::StageTimings& t = p->last_timings();
      expect_parts_cover<lewam::EulerPart>(t.euler_part_ns, lewam::kEulerParts, t.steps_ns, "steps", call);
      expect_parts_cover<lewam::EncoderPart>(t.encoder_part_ns, lewam::kEncoderParts, t.encoder_ns, "encoder", call);
    }
  }
  EXPECT_STREQ(lewam::to_string(lewam::EulerPart::attention_out), "attention_out");
  EXPECT_STREQ(lewam::to_string(static_cast<lewam::EulerPart>(lewam::kEulerParts)), "unknown");
  EXPECT_STREQ(lewam::to_string(lewam::EncoderPart::norm_mlp), "norm_mlp");
  EXPECT_STREQ(lewam::to_string(static_cast<lewam::EncoderPart>(lewam::kEncoderParts)), "unknown");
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
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16, lewam::WeightDtype::int8}) {
    auto p1 = make_policy(dt, 1);
    auto p2 = make_policy(dt, 3, 0);  // every region on the pool, so the partitioning is exercised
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
    // the few-row GEMMs' column split follows the threads' measured rates from call to call; the result must not
    for (int rep = 0; rep < 3; ++rep) {
      ASSERT_EQ(run(*p2, 1, e.data()), lewam::InferStatus::ok);
      EXPECT_EQ(a, e) << "call " << rep + 2 << " on 3 threads changed the result";
    }
    if (dt != lewam::WeightDtype::f32) continue;  // the rest does not depend on the weight dtype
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
    EXPECT_GT(p1->arena_bytes(), 0u);
    EXPECT_EQ(p1->backend_name().rfind("cpu (", 0), 0u) << p1->backend_name();
    EXPECT_GT(p1->last_timings().total_ns, 0);
  }
}

// A bf16 file's attention runs in bf16 by default (K/V packs, queries, probabilities) where the kernels multiply
// bf16 natively, f32 with PolicyOptions::f32_attention and on the widening paths. bf16 attention is independent of
// the thread count; it differs from f32 (the option does something) by about the bf16 rounding of the attention
// operands, far inside the 5e-2 bf16 parity bound; its K/V cache takes less arena. Where attention stays f32 (the
// widening paths, f32 files) the option changes nothing, bit for bit.
TEST(Policy, Bf16AttentionIsCloseToF32AttentionAndSmaller) {
  const auto saved = lewam::kernels::active_isa();
  for (lewam::kernels::Isa isa : lewam::kernels::supported_isas()) {
    lewam::kernels::set_isa(isa);
    const std::string name = lewam::kernels::isa_name(isa);
    auto make = [&](lewam::WeightDtype dt, bool f32_attention, int threads) {
      lewam::PolicyOptions o;
      o.backend = lewam::model::BackendKind::cpu;
      o.threads = threads;
      o.min_parallel_work = 0;
      o.f32_attention = f32_attention;
      auto r = lewam::Policy::create(tiny_model(dt), o);
      EXPECT_TRUE(r.is_ok()) << r.message();
      return r.is_ok() ? std::move(r.value()) : nullptr;
    };
    const bool native = lewam::kernels::multiplies_bf16(isa);
    auto b1 = make(lewam::WeightDtype::bf16, false, 1), b2 = make(lewam::WeightDtype::bf16, false, 2);
    auto f1 = make(lewam::WeightDtype::bf16, true, 1);
    ASSERT_TRUE(b1 && b2 && f1);
    EXPECT_NE(b1->backend_name().find(native ? "bf16 attention" : "f32 attention"), std::string::npos)
        << b1->backend_name();
    EXPECT_NE(f1->backend_name().find("f32 attention"), std::string::npos) << f1->backend_name();
    if (native)
      EXPECT_LT(b1->arena_bytes(), f1->arena_bytes());
    else
      EXPECT_EQ(b1->arena_bytes(), f1->arena_bytes());
    Images im(21);
    const auto noise = noise_for(*b1, 22);
    const size_t n = static_cast<size_t>(b1->horizon() * b1->action_dim());
    std::vector<float> a(n), b(n), f(n);
    auto run = [&](lewam::Policy& p, float* out) {
      return p.infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, noise.data(), out);
    };
    ASSERT_EQ(run(*b1, a.data()), lewam::InferStatus::ok);
    ASSERT_EQ(run(*b2, b.data()), lewam::InferStatus::ok);
    ASSERT_EQ(run(*f1, f.data()), lewam::InferStatus::ok);
    EXPECT_EQ(a, b) << name << ": thread count changed the bf16-attention result";
    double worst = 0, scale = 1;
    for (size_t i = 0; i < n; ++i) {
      worst = std::max(worst, std::fabs(double{a[i]} - f[i]));
      scale = std::max(scale, std::fabs(double{f[i]}));
    }
    std::printf("%s: bf16 vs f32 attention, actions max|diff| / scale = %.2e\n", name.c_str(), worst / scale);
    if (native) {
      EXPECT_GT(worst, 0.0) << name << ": bf16 attention changed nothing";
      EXPECT_LT(worst / scale, 2e-2) << name;
    } else {
      EXPECT_EQ(a, f) << name << ": a widening path's default is f32 attention";
    }
    // f32 weights: the option has nothing to do
    auto g1 = make(lewam::WeightDtype::f32, false, 1), g2 = make(lewam::WeightDtype::f32, true, 1);
    ASSERT_TRUE(g1 && g2);
    ASSERT_EQ(run(*g1, a.data()), lewam::InferStatus::ok);
    ASSERT_EQ(run(*g2, b.data()), lewam::InferStatus::ok);
    EXPECT_EQ(a, b) << name;
    EXPECT_EQ(g1->arena_bytes(), g2->arena_bytes());
  }
  lewam::kernels::set_isa(saved);
}

TEST(Policy, OldFilesWithAnArenaSizeLoadAndBadOptionsAreRefused) {
  // Files written before the backend seam carry their exporter's CPU arena size in config.arena_bytes; it is no
  // longer read, so such a file loads and runs exactly like a new one (arena_bytes = 0).
  const std::string& good = tiny_model(lewam::WeightDtype::f32);
  auto src = lewam::format::WeightFile::open(good);
  ASSERT_TRUE(src.is_ok()) << src.message();
  lewam::ModelConfig cfg = (*src)->config();
  EXPECT_EQ(cfg.arena_bytes, 0u) << "the exporter writes the logical model only";
  cfg.arena_bytes = 75u << 20;
  const std::string old = temp_path("arena.lwm");
  auto w = lewam::format::WeightFileWriter::create(old, cfg);
  ASSERT_TRUE(w.is_ok()) << w.message();
  for (const auto& t : (*src)->tensors()) {
    std::vector<uint64_t> shape(t.shape, t.shape + t.ndim);
    ASSERT_TRUE((*w)->add(t.name, t.dtype, t.layout, shape, t.data, t.nbytes).is_ok());
  }
  ASSERT_TRUE((*w)->finish().is_ok());
  lewam::PolicyOptions po;
  po.backend = lewam::model::BackendKind::cpu;
  auto r_old = lewam::Policy::create(old, po);
  auto r_new = lewam::Policy::create(good, po);
  ASSERT_TRUE(r_old.is_ok()) << r_old.message();
  ASSERT_TRUE(r_new.is_ok()) << r_new.message();
  Images im(3);
  const auto noise = noise_for(*r_new.value(), 4);
  std::vector<float> a(noise.size()), b(noise.size());
  ASSERT_EQ(r_old.value()->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, noise.data(), a.data()),
            lewam::InferStatus::ok);
  ASSERT_EQ(r_new.value()->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, noise.data(), b.data()),
            lewam::InferStatus::ok);
  EXPECT_EQ(a, b);
  std::remove(old.c_str());
  lewam::PolicyOptions o;
  o.threads = 0;
  EXPECT_FALSE(lewam::Policy::create(good, o).is_ok());
  EXPECT_FALSE(lewam::Policy::create(temp_path("does_not_exist.lwm")).is_ok());
}

// ---- RTC chunk guidance (ChunkGuidance) ----

namespace {

struct GuidedRig {
  std::unique_ptr<lewam::Policy> p;
  Images im{21};
  size_t H = 0, A = 0;
  explicit GuidedRig(lewam::WeightDtype dt) : p(make_policy(dt)) {
    if (p) {
      H = static_cast<size_t>(p->horizon());
      A = static_cast<size_t>(p->action_dim());
    }
  }
  lewam::InferStatus run(const std::vector<float>& noise, std::vector<float>& out,
                         const lewam::ChunkGuidance* g = nullptr, lewam::StageCapture* cap = nullptr) {
    out.resize(H * A);
    return p->infer(im.view(im.head), im.view(im.left), im.view(im.right), 1, noise.data(), out.data(), cap, g);
  }
  // The previous chunk shifted by d rows: row k of the new chunk should agree with row k + d of the previous one.
  std::vector<float> shifted(const std::vector<float>& prev, size_t d) const {
    std::vector<float> t(H * A, 0.0f);
    std::copy(prev.begin() + static_cast<std::ptrdiff_t>(d * A), prev.end(), t.begin());
    return t;
  }
  // max over rows [r0, r1) and all dims of |a - b| / std (normalised policy units)
  float max_norm_diff(const std::vector<float>& a, const std::vector<float>& b, size_t r0, size_t r1) const {
    auto src = lewam::format::WeightFile::open(tiny_model(p->config().weight_dtype));
    const float* sd = (*src)->find("action.std")->f32();
    float m = 0.0f;
    for (size_t r = r0; r < r1; ++r)
      for (size_t j = 0; j < A; ++j) m = std::max(m, std::fabs(a[r * A + j] - b[r * A + j]) / sd[j]);
    return m;
  }
};

bool bits_equal(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

}  // namespace

TEST(PolicyGuidance, NullOrZeroRowsIsBitIdentical) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    GuidedRig g(dt);
    ASSERT_TRUE(g.p);
    const auto noise = noise_for(*g.p, 30);
    std::vector<float> base, xn_base(g.H * g.A), out, xn(g.H * g.A);
    lewam::StageCapture cap_base, cap;
    cap_base.normalized_actions = xn_base.data();
    cap.normalized_actions = xn.data();
    ASSERT_EQ(g.run(noise, base, nullptr, &cap_base), lewam::InferStatus::ok);
    // explicit null
    ASSERT_EQ(g.run(noise, out, nullptr, &cap), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(base, out));
    // target_rows == 0, with a null target and with a target full of NaN (never read)
    lewam::ChunkGuidance z;
    ASSERT_EQ(g.run(noise, out, &z, &cap), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(base, out));
    EXPECT_TRUE(bits_equal(xn_base, xn));
    std::vector<float> nan_target(g.H * g.A, std::nanf(""));
    z.target = nan_target.data();
    z.delay = 3;
    z.execution_horizon = 20;
    ASSERT_EQ(g.run(noise, out, &z, &cap), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(base, out));
    EXPECT_TRUE(bits_equal(xn_base, xn));
    // rows > 0 but every weight 0 (d = s = 0): the guided path takes the plain update row by row
    std::vector<float> target = g.shifted(base, 2);
    lewam::ChunkGuidance w0;
    w0.target = target.data();
    w0.target_rows = static_cast<int>(g.H - 2);
    ASSERT_EQ(g.run(noise, out, &w0), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(base, out));
    // a guided call leaves nothing behind: the next unguided call is bit-identical to the first
    lewam::ChunkGuidance full = w0;
    full.delay = 2;
    full.execution_horizon = 24;
    ASSERT_EQ(g.run(noise_for(*g.p, 31), out, &full), lewam::InferStatus::ok);
    ASSERT_EQ(g.run(noise, out), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(base, out));
  }
}

TEST(PolicyGuidance, BadGuidanceIsRefused) {
  GuidedRig g(lewam::WeightDtype::f32);
  ASSERT_TRUE(g.p);
  const auto noise = noise_for(*g.p, 32);
  std::vector<float> base, out;
  ASSERT_EQ(g.run(noise, base), lewam::InferStatus::ok);
  std::vector<float> target = g.shifted(base, 2);
  lewam::ChunkGuidance ok;
  ok.target = target.data();
  ok.target_rows = static_cast<int>(g.H - 2);
  ok.delay = 2;
  ok.execution_horizon = 24;
  ASSERT_EQ(g.run(noise, out, &ok), lewam::InferStatus::ok);
  const int H = static_cast<int>(g.H);
  const float inf = std::numeric_limits<float>::infinity();
  struct Case {
    const char* what;
    std::function<void(lewam::ChunkGuidance&, std::vector<float>&)> edit;
  };
  const Case cases[] = {
      {"null target with rows > 0", [](auto& c, auto&) { c.target = nullptr; }},
      {"rows > horizon", [&](auto& c, auto&) { c.target_rows = H + 1; }},
      {"rows < 0", [](auto& c, auto&) { c.target_rows = -1; }},
      {"delay < 0", [](auto& c, auto&) { c.delay = -1; }},
      {"execution_horizon < delay", [](auto& c, auto&) { c.execution_horizon = 1; }},
      {"NaN target", [&](auto&, auto& t) { t[5 * g.A + 3] = std::nanf(""); }},
      {"Inf target (last valid row)", [&](auto& c, auto& t) { t[static_cast<size_t>(c.target_rows - 1) * g.A] = -inf; }},
      {"NaN cap", [](auto& c, auto&) { c.max_guidance_weight = std::nanf(""); }},
      {"Inf cap", [&](auto& c, auto&) { c.max_guidance_weight = inf; }},
      {"negative cap", [](auto& c, auto&) { c.max_guidance_weight = -1.0f; }},
      {"rows == 0 but delay < 0", [](auto& c, auto&) { c.target_rows = 0; c.delay = -2; }},
  };
  for (const auto& c : cases) {
    lewam::ChunkGuidance bad = ok;
    std::vector<float> t = target;
    bad.target = t.data();
    c.edit(bad, t);
    std::vector<float> sentinel(g.H * g.A, 123.0f);
    out = sentinel;
    EXPECT_EQ(g.p->infer(g.im.view(g.im.head), g.im.view(g.im.left), g.im.view(g.im.right), 1, noise.data(),
                         out.data(), nullptr, &bad),
              lewam::InferStatus::bad_guidance)
        << c.what;
    EXPECT_EQ(out, sentinel) << c.what << ": a refused call wrote actions";
  }
  EXPECT_NE(std::string(lewam::to_string(lewam::InferStatus::bad_guidance)).find("bad_guidance"), std::string::npos);
  // non-finite values past target_rows are never read; execution_horizon past the horizon is allowed
  std::vector<float> t = target;
  for (size_t i = (g.H - 2) * g.A; i < t.size(); ++i) t[i] = std::nanf("");
  lewam::ChunkGuidance tail = ok;
  tail.target = t.data();
  std::vector<float> a, b;
  ASSERT_EQ(g.run(noise, a, &tail), lewam::InferStatus::ok);
  ASSERT_EQ(g.run(noise, b, &ok), lewam::InferStatus::ok);
  EXPECT_TRUE(bits_equal(a, b));
  tail.execution_horizon = 1000;
  EXPECT_EQ(g.run(noise, a, &tail), lewam::InferStatus::ok);
  // and the policy is still fine after the refusals
  ASSERT_EQ(g.run(noise, out), lewam::InferStatus::ok);
  EXPECT_TRUE(bits_equal(base, out));
}

TEST(PolicyGuidance, PullsTheCommittedRowsOntoTheTarget) {
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    GuidedRig g(dt);
    ASSERT_TRUE(g.p);
    const size_t d = 2, s = g.p->config().execute_steps;
    ASSERT_LT(s, g.H);
    std::vector<float> prev, plain, guided, weak;
    ASSERT_EQ(g.run(noise_for(*g.p, 40), prev), lewam::InferStatus::ok);
    const auto noise = noise_for(*g.p, 41);  // the next inference draws fresh noise
    ASSERT_EQ(g.run(noise, plain), lewam::InferStatus::ok);
    std::vector<float> target = g.shifted(prev, d);
    target.resize((g.H - d) * g.A);  // exactly target_rows rows: ASan catches a read past them
    lewam::ChunkGuidance c;
    c.target = target.data();
    c.target_rows = static_cast<int>(g.H - d);
    c.delay = static_cast<int>(d);
    c.execution_horizon = static_cast<int>(s);
    ASSERT_EQ(g.run(noise, guided, &c), lewam::InferStatus::ok);
    c.max_guidance_weight = 1.0f;
    ASSERT_EQ(g.run(noise, weak, &c), lewam::InferStatus::ok);
    const float e_plain = g.max_norm_diff(plain, target, 0, d), e_guided = g.max_norm_diff(guided, target, 0, d),
                e_weak = g.max_norm_diff(weak, target, 0, d);
    std::printf("  %s: rows < d, max |a - target| / std: unguided %.4f, cap 1 %.4f, cap 10 (default) %.5f\n",
                dt == lewam::WeightDtype::bf16 ? "bf16" : "f32", e_plain, e_weak, e_guided);
    ASSERT_GT(e_plain, 0.5f) << "the test needs chunks that disagree";
    // Sign and strength: the guidance moves the committed rows toward the target, more with a higher cap.
    EXPECT_LT(e_weak, e_plain);
    EXPECT_LT(e_guided, e_weak);
    // At the default cap the committed rows land on the target: tolerance in docs/architecture.md "RTC guidance".
    EXPECT_LT(e_guided, 0.05f);
    EXPECT_LT(e_guided, 0.01f * e_plain);
    // The soft-masked rows [d, s) are pulled too, less than the committed ones.
    EXPECT_LT(g.max_norm_diff(guided, target, d, s), g.max_norm_diff(plain, target, d, s));
    // Deterministic.
    std::vector<float> again;
    c.max_guidance_weight = lewam::ChunkGuidance::kDefaultMaxGuidanceWeight;
    ASSERT_EQ(g.run(noise, again, &c), lewam::InferStatus::ok);
    EXPECT_TRUE(bits_equal(guided, again));
  }
}

TEST(PolicyGuidance, ThreadCountAndAllocation) {
  auto p1 = make_policy(lewam::WeightDtype::f32, 1);
  auto p2 = make_policy(lewam::WeightDtype::f32, 3, 0);
  ASSERT_TRUE(p1 && p2);
  Images im(22);
  const size_t n = static_cast<size_t>(p1->horizon() * p1->action_dim());
  const auto noise = noise_for(*p1, 42);
  std::vector<float> target(n, 0.25f), a(n), b(n);
  lewam::ChunkGuidance c;
  c.target = target.data();
  c.target_rows = p1->horizon() - 3;
  c.delay = 3;
  c.execution_horizon = 20;
  lewam::test::alloc::Window w(lewam::test::alloc::Scope::all_threads);
  const auto sa = p1->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, noise.data(), a.data(), nullptr, &c);
  const auto sb = p2->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, nullptr, b.data(), nullptr, &c);
  w.stop();
  EXPECT_EQ(sa, lewam::InferStatus::ok);
  EXPECT_EQ(sb, lewam::InferStatus::ok);
  EXPECT_EQ(w.count(), 0u) << "heap allocations inside a guided infer()";
  ASSERT_EQ(p2->infer(im.view(im.head), im.view(im.left), im.view(im.right), 0, noise.data(), b.data(), nullptr, &c),
            lewam::InferStatus::ok);
  EXPECT_EQ(a, b) << "thread count changed the guided result";
}

TEST(PolicyGuidance, GuidanceBuffersAreLogicalBuffersOfTheGraph) {
  auto src = lewam::format::WeightFile::open(tiny_model(lewam::WeightDtype::f32));
  ASSERT_TRUE(src.is_ok());
  const lewam::ModelConfig cfg = (*src)->config();
  const size_t H = cfg.predictor.horizon, A = cfg.predictor.action_dim;
  EXPECT_EQ(lewam::model::buffer_floats(cfg, lewam::model::Buf::guide_target), H * A);
  EXPECT_EQ(lewam::model::buffer_floats(cfg, lewam::model::Buf::guide_weight), H);
  EXPECT_EQ(lewam::model::buffer_floats(cfg, lewam::model::Buf::act_x), H * A);
}

// The GLES backend has no int8 kernels: asked for explicitly it refuses an int8 file by name (before touching EGL);
// automatic runs it on the CPU.
TEST(Policy, GlesRefusesInt8FilesAndAutomaticRunsThemOnTheCpu) {
  lewam::PolicyOptions o;
  o.backend = lewam::model::BackendKind::gles;
  auto r = lewam::Policy::create(tiny_model(lewam::WeightDtype::int8), o);
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("does not run int8 weight files"), std::string::npos) << r.message();
  o.backend = lewam::model::BackendKind::automatic;
  auto a = lewam::Policy::create(tiny_model(lewam::WeightDtype::int8), o);
  ASSERT_TRUE(a.is_ok()) << a.message();
  EXPECT_NE(a.value()->backend_name().find("int8"), std::string::npos) << a.value()->backend_name();
}
