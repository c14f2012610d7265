// lewam-infer's contract: exit 0 + ACTIONS.json on good input, exit 1 with a clear stderr message on bad images /
// noise / task, exit 2 on usage errors; --dump-stages writes every stage file with the documented size.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <sstream>
#include <string>
#include <utility>
#include <vector>
#include <vector>

#include "cli_run.h"
#include "without_head.h"
#include "lewam/exporter/export.h"

namespace fs = std::filesystem;

namespace {

using lewam::test::CliResult;

class InferCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fs::path(::testing::TempDir()) / ("lewam_infer_cli_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 11);
    auto r = lewam::exporter::export_model(ck, (dir_ / "m.lwm").string(), {});
    ASSERT_TRUE(r.is_ok()) << r.message();
    horizon_ = r->config.predictor.horizon;
    adim_ = r->config.predictor.action_dim;
    tasks_ = r->config.predictor.num_tasks;
    std::mt19937 g(1);
    auto rnd = [&](int h, int w, int type) {
      cv::Mat m(h, w, type);
      cv::randu(m, 0, CV_MAT_DEPTH(type) == CV_16U ? 65535 : 255);
      return m;
    };
    cv::imwrite((dir_ / "rgb.png").string(), rnd(240, 320, CV_8UC3));
    cv::imwrite((dir_ / "gray.png").string(), rnd(240, 320, CV_8UC1));
    cv::imwrite((dir_ / "rgba.png").string(), rnd(240, 320, CV_8UC4));
    cv::imwrite((dir_ / "deep.png").string(), rnd(240, 320, CV_16UC3));
    cv::imwrite((dir_ / "wide.png").string(), rnd(180, 320, CV_8UC3));
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }

  static CliResult run(const std::string& args) {
    return lewam::test::run_cli(LEWAM_INFER_EXE, args, (dir_ / "stderr.txt").string());
  }
  static std::string base(const std::string& head = "rgb.png") {
    return "--weights " + (dir_ / "m.lwm").string() + " --head " + (dir_ / head).string() + " --left " +
           (dir_ / "rgb.png").string() + " --right " + (dir_ / "rgb.png").string();
  }
  static inline fs::path dir_;
  static inline uint32_t horizon_ = 0, adim_ = 0, tasks_ = 0;
};

TEST_F(InferCli, GoodRunWritesActionsAndStages) {
  const fs::path out = dir_ / "a.json", dump = dir_ / "dump";
  fs::create_directories(dump);
  const CliResult r = run(base() + " --task 0 --output " + out.string() + " --dump-stages " + dump.string());
  ASSERT_EQ(r.code, 0) << r.err;
  std::ifstream f(out);
  const auto j = nlohmann::json::parse(f);
  ASSERT_EQ(j["actions"].size(), horizon_);
  ASSERT_EQ(j["actions"][0].size(), adim_);
  const size_t ha = size_t{horizon_} * adim_ * 4;
  EXPECT_EQ(fs::file_size(dump / "actions.f32"), ha);
  EXPECT_EQ(fs::file_size(dump / "normalized_actions.f32"), ha);
  EXPECT_EQ(fs::file_size(dump / "first_velocity.f32"), ha);
  for (const char* n : {"encoder_input.f32", "encoder_layers.f32", "fused.f32", "vision_tokens.f32"})
    EXPECT_GT(fs::file_size(dump / n), 0u) << n;
}

TEST_F(InferCli, BadImagesAreRejected) {
  for (auto [file, what] : {std::pair<const char*, const char*>{"gray.png", "grayscale"}, {"rgba.png", "RGBA"},
                            {"deep.png", "16-bit"}, {"wide.png", "not 4:3"}}) {
    const CliResult r = run(base(file) + " --task 0");
    EXPECT_EQ(r.code, 1) << file;
    EXPECT_NE(r.err.find(what), std::string::npos) << file << ": " << r.err;
    EXPECT_NE(r.err.find("head"), std::string::npos) << r.err;
  }
}

TEST_F(InferCli, BadNoiseTaskAndUsage) {
  const fs::path noise = dir_ / "noise.f32";
  {
    std::ofstream f(noise, std::ios::binary);
    std::string bytes(size_t{horizon_} * adim_ * 4 - 4, '\0');
    f << bytes;
  }
  CliResult r = run(base() + " --task 0 --noise " + noise.string());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("expected " + std::to_string(size_t{horizon_} * adim_ * 4)), std::string::npos) << r.err;
  r = run(base() + " --task " + std::to_string(tasks_));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("out of range"), std::string::npos) << r.err;
  r = run(base() + " --task x");  // a task name, and this file stores none
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("stores no task names"), std::string::npos) << r.err;
  EXPECT_EQ(run(base() + " --task -1").code, 2);  // usage: not a name, not an id
  r = run("--weights " + (dir_ / "nope.lwm").string() + " --head a --left b --right c --task 0");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("nope.lwm"), std::string::npos) << r.err;
}

// Numbers are strict (the range is named), a directory or FIFO as --noise is named at once (a directory
// read as 9223372036854775807 bytes, a FIFO blocked), and image messages come from us, naming the limits.
TEST_F(InferCli, StrictNumbersAndFileTypes) {
  for (auto [args, want] : std::vector<std::pair<std::string, std::string>>{
           {" --task 2.7", "--task: expected an integer in [0, 65535], got '2.7'"},
           {" --task 1e10", "--task: expected an integer in [0, 65535], got '1e10'"},
           {" --task 0 --threads 99999999999", "--threads: expected an integer in [1, 16], got '99999999999'"},
           {" --task 0 --threads -3", "--threads: expected an integer in [1, 16], got '-3'"}}) {
    const CliResult r = run(base() + args);
    EXPECT_EQ(r.code, 2) << args << ": " << r.err;
    EXPECT_NE(r.err.find(want), std::string::npos) << args << ": " << r.err;
  }
  CliResult r = run(base() + " --task 0 --noise " + dir_.string());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("noise file " + dir_.string() + ": is a directory"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find("9223372036854775807"), std::string::npos) << r.err;
  const fs::path fifo = dir_ / "noise.fifo";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  r = run(base() + " --task 0 --noise " + fifo.string());  // would block forever on a plain open
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("not a regular file"), std::string::npos) << r.err;
  r = run(base() + " --task 0 --guide-target " + dir_.string() + " --guide-delay 1 --guide-horizon 2");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("guidance target " + dir_.string() + ": is a directory"), std::string::npos) << r.err;
  // A missing image: our line first (no OpenCV warning before it).
  r = run(base("missing.png") + " --task 0");
  EXPECT_EQ(r.code, 1);
  EXPECT_EQ(r.err.rfind("lewam-infer: head image ", 0), 0u) << r.err;
  // Too large: the message names the 4096 limit (checked from the PNG header, before decoding).
  {
    const unsigned char png[] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n', 0, 0, 0, 13, 'I', 'H', 'D', 'R',
                                 0, 0, 0x13, 0x88, 0, 0, 0x0E, 0xA6, 8, 2, 0, 0, 0, 0, 0, 0, 0};  // 5000x3750
    std::ofstream f(dir_ / "huge.png", std::ios::binary);
    f.write(reinterpret_cast<const char*>(png), sizeof png);
  }
  r = run(base("huge.png") + " --task 0");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("5000x3750 is too large (at most 4096x4096)"), std::string::npos) << r.err;
}

TEST_F(InferCli, GuidanceFlags) {
  const fs::path target = dir_ / "target.f32", bad = dir_ / "target_bad.f32", out = dir_ / "g.json";
  {
    std::ofstream f(target, std::ios::binary);
    const std::vector<float> t(size_t{horizon_ - 2} * adim_, 0.1f);
    f.write(reinterpret_cast<const char*>(t.data()), static_cast<std::streamsize>(t.size() * 4));
    std::ofstream b(bad, std::ios::binary);
    b.write(reinterpret_cast<const char*>(t.data()), static_cast<std::streamsize>(adim_ * 4 - 4));
  }
  const std::string g = " --task 0 --guide-target " + target.string();
  CliResult r = run(base() + g + " --guide-delay 2 --guide-horizon 20 --output " + out.string());
  ASSERT_EQ(r.code, 0) << r.err;
  std::ifstream f(out);
  const auto j = nlohmann::json::parse(f);
  EXPECT_EQ(j["guidance"]["target_rows"], horizon_ - 2);
  EXPECT_EQ(j["guidance"]["delay"], 2);
  EXPECT_EQ(j["guidance"]["execution_horizon"], 20);
  EXPECT_EQ(j["guidance"]["max_guidance_weight"], 10.0);
  EXPECT_EQ(run(base() + g + " --guide-delay 2 --guide-horizon 20 --guide-max-weight 4").code, 0);
  EXPECT_EQ(run(base() + g + " --guide-delay 2").code, 2);                            // horizon missing
  EXPECT_EQ(run(base() + " --task 0 --guide-delay 2 --guide-horizon 3").code, 2);     // no target
  EXPECT_EQ(run(base() + g + " --guide-delay 5 --guide-horizon 3").code, 2);          // s < d
  EXPECT_EQ(run(base() + g + " --guide-delay -1 --guide-horizon 3").code, 2);
  EXPECT_EQ(run(base() + g + " --guide-delay 1 --guide-horizon 3 --guide-max-weight nan").code, 2);
  r = run(base() + " --task 0 --guide-target " + bad.string() + " --guide-delay 1 --guide-horizon 3");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("guidance target"), std::string::npos) << r.err;
}

}  // namespace

// The world model's outputs: --future-offset / --future-out and --observed-out write float32 [patches][encoder dim];
// an offset outside [1, horizon] and a file without the head are clear errors (exit 1); a lone flag is a usage error.
TEST_F(InferCli, WorldModelFlags) {
  const size_t feat = 16 * 64 * 4;  // the tiny synthetic model: 4x4 patches of 64 channels
  const fs::path fut = dir_ / "future.f32", obs = dir_ / "observed.f32";
  CliResult r = run(base() + " --task 0 --output " + (dir_ / "w.json").string() + " --future-offset " +
                    std::to_string(horizon_) + " --future-out " + fut.string() + " --observed-out " + obs.string());
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(fs::file_size(fut), feat);
  EXPECT_EQ(fs::file_size(obs), feat);
  r = run(base() + " --task 0 --future-offset " + std::to_string(horizon_ + 1) + " --future-out " + fut.string());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("future offset " + std::to_string(horizon_ + 1) + " is out of range"), std::string::npos)
      << r.err;
  r = run(base() + " --task 0 --future-offset 0 --future-out " + fut.string());
  EXPECT_EQ(r.code, 2) << r.err;
  r = run(base() + " --task 0 --future-offset 1");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("--future-offset and --future-out go together"), std::string::npos) << r.err;
  r = run(base() + " --task 0 --dump-future 1,2");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("--dump-future needs --dump-stages"), std::string::npos) << r.err;
  const fs::path dump = dir_ / "dump_future";
  fs::create_directories(dump);
  r = run(base() + " --task 0 --output " + (dir_ / "w2.json").string() + " --dump-stages " + dump.string() +
          " --dump-future 1,2");
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* n : {"future_k1.f32", "future_k2.f32", "observed.f32"}) EXPECT_EQ(fs::file_size(dump / n), feat) << n;
}

using lewam::test::WithoutHead;

TEST_F(InferCli, WorldModelFlagsOnAFileWithoutTheHeadAreAClearError) {
  auto ck = lewam::exporter::make_synthetic_checkpoint(lewam::exporter::SyntheticKind::tiny, 11);
  ck.tensors = std::make_unique<WithoutHead>(std::move(ck.tensors));
  const fs::path model = dir_ / "nohead.lwm";
  ASSERT_TRUE(lewam::exporter::export_model(ck, model.string(), {}).is_ok());
  const std::string args = "--weights " + model.string() + " --head " + (dir_ / "rgb.png").string() + " --left " +
                           (dir_ / "rgb.png").string() + " --right " + (dir_ / "rgb.png").string() + " --task 0";
  CliResult r = run(args + " --future-offset 1 --future-out " + (dir_ / "f.f32").string());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("has no world-model head"), std::string::npos) << r.err;
  r = run(args + " --observed-out " + (dir_ / "o.f32").string());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("has no world-model head"), std::string::npos) << r.err;
  EXPECT_EQ(run(args + " --output " + (dir_ / "plain.json").string()).code, 0) << "the file itself runs";
}
