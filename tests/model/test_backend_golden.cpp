// The CPU backend reproduces, bit for bit, the outputs of the runtime before the backend seam existed.
//
// tests/model/golden/cpu_before_seam.txt was written by this program (`--record FILE`) from the code at the commit
// before the graph moved onto the Backend interface (the fused policy.cpp), on an AVX-512-BF16 x86-64 machine, for
// every ISA path that machine runs. The test recomputes each case with today's code and compares the float bits of
// the denormalised actions, the normalised actions and the first Euler velocity. A case whose ISA this CPU lacks is
// skipped (and said so); at least the portable path always runs. The bf16 cases run with PolicyOptions::f32_attention
// (the recorded runtime had only f32 attention); bf16 attention is checked against the oracle by the parity tests
// and against f32 attention by test_policy's BfloatAttention tests.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "lewam/exporter/export.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

#ifndef LEWAM_GOLDEN_FILE
#error "LEWAM_GOLDEN_FILE must name tests/model/golden/cpu_before_seam.txt"
#endif

namespace {

struct Case {
  std::string name;
  std::vector<uint32_t> bits;
};

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "lewam_golden_" + std::to_string(::getpid()) + "_" + name;
}

std::vector<uint8_t> image(uint32_t seed, int w, int h) {
  std::mt19937 g(seed);
  std::vector<uint8_t> v(static_cast<size_t>(w) * h * 3);
  for (auto& b : v) b = static_cast<uint8_t>(g() & 0xff);
  return v;
}

void append_bits(std::vector<uint32_t>& out, const std::vector<float>& v) {
  for (float f : v) {
    uint32_t u;
    std::memcpy(&u, &f, 4);
    out.push_back(u);
  }
}

// Every case this CPU can run: dtype × ISA × {unguided, guided} × threads {1, 2}.
std::vector<Case> compute_cases(std::string* error) {
  std::vector<Case> cases;
  const auto saved = lewam::kernels::active_isa();
  for (auto dt : {lewam::WeightDtype::f32, lewam::WeightDtype::bf16}) {
    const std::string dname = dt == lewam::WeightDtype::bf16 ? "bf16" : "f32";
    const std::string path = temp_path(dname + ".lwm");
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 11);
    lewam::exporter::ExportOptions eo;
    eo.dtype = dt;
    if (auto r = lewam::exporter::export_model(ck, path, eo); !r.is_ok()) {
      *error = r.message();
      return {};
    }
    for (lewam::kernels::Isa isa : lewam::kernels::supported_isas()) {
      lewam::kernels::set_isa(isa);
      for (int threads : {1, 2}) {
        lewam::PolicyOptions po;
        po.backend = lewam::model::BackendKind::cpu;
        po.threads = threads;
        po.f32_attention = true;  // the recorded runtime's attention was f32 for both dtypes
        auto pr = lewam::Policy::create(path, po);
        if (!pr.is_ok()) {
          *error = pr.message();
          return {};
        }
        auto& p = *pr.value();
        const int H = p.horizon(), A = p.action_dim();
        // Two camera sizes: the head at the canvas size's multiple, wrists at a size that needs resampling.
        const auto head = image(1, 320, 240), left = image(2, 160, 120), right = image(3, 200, 150);
        const lewam::ImageView hv{head.data(), 320, 240, 960}, lv{left.data(), 160, 120, 480},
            rv{right.data(), 200, 150, 600};
        std::mt19937 g(5);
        std::normal_distribution<float> nd;
        std::vector<float> noise(static_cast<size_t>(H * A));
        for (auto& x : noise) x = nd(g);
        for (int guided : {0, 1}) {
          std::vector<float> out(static_cast<size_t>(H * A)), norm(out.size()), v0(out.size()), target(out.size());
          for (size_t i = 0; i < target.size(); ++i) target[i] = 0.05f * static_cast<float>(i % 7) - 0.1f;
          lewam::ChunkGuidance gd;
          gd.target = target.data();
          gd.target_rows = H;
          gd.delay = 2;
          gd.execution_horizon = H > 5 ? 5 : H;
          lewam::StageCapture cap;
          cap.normalized_actions = norm.data();
          cap.first_velocity = v0.data();
          const auto st = p.infer(hv, lv, rv, 1, noise.data(), out.data(), &cap, guided ? &gd : nullptr);
          if (st != lewam::InferStatus::ok) {
            *error = std::string("infer: ") + lewam::to_string(st);
            return {};
          }
          Case c;
          c.name = dname + "." + lewam::kernels::isa_name(isa) + ".t" + std::to_string(threads) +
                   (guided ? ".guided" : ".plain");
          append_bits(c.bits, out);
          append_bits(c.bits, norm);
          append_bits(c.bits, v0);
          cases.push_back(std::move(c));
        }
      }
    }
    std::remove(path.c_str());
  }
  lewam::kernels::set_isa(saved);
  return cases;
}

std::map<std::string, std::vector<uint32_t>> read_golden(const std::string& path) {
  std::map<std::string, std::vector<uint32_t>> m;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ls(line);
    std::string name;
    size_t n = 0;
    ls >> name >> n;
    std::vector<uint32_t> bits(n);
    for (auto& b : bits) ls >> std::hex >> b;
    if (ls.fail()) return {};
    m[name] = std::move(bits);
  }
  return m;
}

TEST(CpuBackendGolden, BitIdenticalToTheCodeBeforeTheSeam) {
  const auto golden = read_golden(LEWAM_GOLDEN_FILE);
  ASSERT_FALSE(golden.empty()) << "cannot read " << LEWAM_GOLDEN_FILE;
  std::string err;
  const auto cases = compute_cases(&err);
  ASSERT_TRUE(err.empty()) << err;
  size_t compared = 0;
  for (const auto& c : cases) {
    auto it = golden.find(c.name);
    if (it == golden.end()) {
      std::printf("  %s: not in the golden file (an ISA the recording machine lacked), skipped\n", c.name.c_str());
      continue;
    }
    ASSERT_EQ(it->second.size(), c.bits.size()) << c.name;
    size_t diff = 0, first = 0;
    for (size_t i = 0; i < c.bits.size(); ++i)
      if (c.bits[i] != it->second[i] && diff++ == 0) first = i;
    EXPECT_EQ(diff, 0u) << c.name << ": " << diff << " of " << c.bits.size() << " floats differ, first at " << first;
    ++compared;
  }
  std::printf("  %zu cases compared bit for bit\n", compared);
  EXPECT_GE(compared, 8u) << "the portable path alone gives 8 cases";
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 3 && std::string(argv[1]) == "--record") {
    std::string err;
    const auto cases = compute_cases(&err);
    if (!err.empty()) {
      std::fprintf(stderr, "record: %s\n", err.c_str());
      return 1;
    }
    std::ofstream out(argv[2]);
    out << "# LeWAM CPU outputs before the backend seam (tests/model/test_backend_golden.cpp --record).\n"
           "# <case> <count> <float bits, hex>: actions, normalised actions, first velocity\n";
    for (const auto& c : cases) {
      out << c.name << ' ' << c.bits.size();
      for (uint32_t b : c.bits) out << ' ' << std::hex << b << std::dec;
      out << '\n';
    }
    std::fprintf(stderr, "record: %zu cases written to %s\n", cases.size(), argv[2]);
    return out ? 0 : 1;
  }
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
