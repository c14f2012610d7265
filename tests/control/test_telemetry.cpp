// Telemetry files: every write is checked. A file that cannot be written (here a link to /dev/full, which accepts
// open() and fails every write with ENOSPC, like a full filesystem) is reported by path, call and errno; the
// rollout's report and its printed summary say so instead of claiming the files were written.
#include <gtest/gtest.h>
#include <chrono>
#include <sys/stat.h>

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "lewam/control/fake_arm_system.h"
#include "lewam/control/telemetry.h"
#include "lewam/control/timing_plot.h"
#include "rollout_fixture.h"
#include "../common/temp_files.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;

namespace {
constexpr int64_t MS = 1'000'000;
const std::string kFull = std::strerror(ENOSPC);

// A fresh folder; each named file in it is a symbolic link to /dev/full.
std::string folder(const std::string& name, std::initializer_list<const char*> full = {}) {
  const std::string dir = ::testing::TempDir() + "lewam_telemetry_" + std::to_string(::getpid()) + "_" + name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  remove_at_exit(dir, true);
  for (const char* f : full) std::filesystem::create_symlink("/dev/full", dir + "/" + f);
  return dir;
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// A started Telemetry writing into dir, fed n ticks, one chunk and one event, then stopped.
void feed(Telemetry& t, int n) {
  ASSERT_TRUE(t.start(1'000'000'000).is_ok());
  for (int i = 0; i < n; ++i) {
    TickRecord r;
    r.t_sched_ns = 1'000'000'000 + i * 33 * MS;
    r.tick = static_cast<uint32_t>(i);
    r.chunk_id = 1;
    t.push_tick(r);
    if (i % 256 == 255) sleep_until_ns(mono_ns() + 30 * MS);  // let the writer drain
  }
  ChunkRecord c;
  c.chunk_id = 1;
  t.push_chunk(c);
  WatchdogEvent e{};
  t.push_event(e);
  t.stop();
}
}  // namespace

TEST(Telemetry, WriteFileNamesThePathAndErrno) {
  const Status s = write_file("/dev/full", "x", 1);
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("'/dev/full'"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find(kFull), std::string::npos) << s.message();
  const std::string dir = folder("write_file");
  ASSERT_TRUE(write_file(dir + "/a.txt", "hello", 5).is_ok());
  EXPECT_EQ(slurp(dir + "/a.txt"), "hello");
  const Status missing = write_file(dir + "/no/such/folder.txt", "x", 1);
  EXPECT_NE(missing.message().find(std::strerror(ENOENT)), std::string::npos) << missing.message();
}

// A FIFO where a CSV goes (no reader): start() refuses it at once instead of blocking in the open.
TEST(Telemetry, AFifoInPlaceOfACsvIsRefusedWithoutBlocking) {
  const std::string dir = folder("fifo");
  ASSERT_EQ(::mkfifo((dir + "/ticks.csv").c_str(), 0644), 0);
  TelemetryOptions o;
  o.dir = dir;
  Telemetry t(o);
  const auto t0 = std::chrono::steady_clock::now();
  const Status s = t.start(1'000'000'000);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(2));
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("ticks.csv"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("FIFO"), std::string::npos) << s.message();
}

TEST(Telemetry, HealthyFilesReportOk) {
  const std::string dir = folder("ok");
  TelemetryOptions o;
  o.dir = dir;
  Telemetry t(o);
  feed(t, 100);
  EXPECT_TRUE(t.files_status().is_ok()) << t.files_status().message();
  const std::string ticks = slurp(dir + "/ticks.csv");
  EXPECT_EQ(std::count(ticks.begin(), ticks.end(), '\n'), 101);  // header + one line per tick
  const std::string chunks = slurp(dir + "/chunks.csv");
  EXPECT_EQ(std::count(chunks.begin(), chunks.end(), '\n'), 2);  // header + the one chunk
}

TEST(Telemetry, AFailedCsvIsReportedByNameWithErrno) {
  // Few ticks: the failure shows only when the buffer is flushed at stop(); many: already while writing.
  for (int n : {10, 5000}) {
    const std::string dir = folder("csv" + std::to_string(n), {"ticks.csv"});
    TelemetryOptions o;
    o.dir = dir;
    Telemetry t(o);
    feed(t, n);
    const Status s = t.files_status();
    ASSERT_FALSE(s.is_ok()) << n;
    EXPECT_NE(s.message().find(dir + "/ticks.csv"), std::string::npos) << s.message();
    EXPECT_NE(s.message().find(kFull), std::string::npos) << s.message();
    EXPECT_EQ(s.message().find("chunks.csv"), std::string::npos) << s.message();  // that one was written
    EXPECT_FALSE(slurp(dir + "/chunks.csv").empty());
  }
}

TEST(Telemetry, AFailedPlotIsReportedWithErrno) {
  const std::string dir = folder("plot");
  TelemetryOptions o;
  Telemetry t(o);
  feed(t, 50);
  const Status bad = write_timing_plot(t, "/dev/full");
  ASSERT_FALSE(bad.is_ok());
  EXPECT_NE(bad.message().find(kFull), std::string::npos) << bad.message();
  ASSERT_TRUE(write_timing_plot(t, dir + "/timing.png").is_ok());
  EXPECT_EQ(slurp(dir + "/timing.png").substr(1, 3), "PNG");
}

TEST(Telemetry, RolloutReportsEveryFileItCouldNotWrite) {
  const std::string dir = folder("rollout", {"events.csv", "timing.png", "summary.txt"});
  FakePolicy policy(FakePolicyConfig{.latency_ns = 20 * MS});
  FakeArmSystem arm(FakeArmConfig{});
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(0.5);
  cfg.telemetry_dir = dir;
  cfg.write_plot = write_timing_plot;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const std::string m = rep->telemetry_status.message();
  ASSERT_FALSE(rep->telemetry_status.is_ok());
  for (const char* f : {"events.csv", "timing.png", "summary.txt"}) {
    EXPECT_NE(m.find(dir + "/" + f), std::string::npos) << f << ": " << m;
  }
  EXPECT_EQ(m.find("ticks.csv"), std::string::npos) << m;
  EXPECT_NE(m.find(kFull), std::string::npos) << m;
  const std::string text = rep->summary.to_text();
  EXPECT_NE(text.find("telemetry           FAILED: "), std::string::npos) << text;
  EXPECT_NE(text.find("summary.txt"), std::string::npos) << text;
  EXPECT_GT(slurp(dir + "/ticks.csv").size(), 1000u);
}

namespace lewam::control {
namespace {

// Holds of at most two ticks (async with the horizon's tail holds one per cycle) are counted in the summary, not
// listed; a longer hold and its resume are listed.
TEST(Telemetry, SummaryCountsBriefHoldsAndListsLongOnes) {
  constexpr int64_t S = 1'000'000'000;
  Summary s;
  s.start_ns = 10 * S;
  s.period_ns = 33'333'333;
  auto ev = [](WatchdogEventKind k, int64_t t, int64_t ref) {
    WatchdogEvent e{};
    e.kind = k;
    e.t_ns = t;
    e.reference_ns = ref;
    return e;
  };
  s.events = {ev(WatchdogEventKind::inference_hold, 11 * S, 11 * S),
              ev(WatchdogEventKind::inference_resumed, 11 * S + 33'400'000, 11 * S),   // one tick
              ev(WatchdogEventKind::inference_hold, 12 * S, 12 * S),
              ev(WatchdogEventKind::inference_resumed, 12 * S + 66'600'000, 12 * S),   // two ticks
              ev(WatchdogEventKind::inference_hold, 13 * S, 13 * S),
              ev(WatchdogEventKind::inference_resumed, 13 * S + 500'000'000, 13 * S)};  // 15 ticks: listed
  const std::string text = s.to_text();
  EXPECT_NE(text.find("watchdog events     6 (2 inference holds of at most two ticks and their resumes not listed"),
            std::string::npos) << text;
  EXPECT_EQ(text.find("1.000 s  inference_hold"), std::string::npos) << text;
  EXPECT_EQ(text.find("2.000 s  inference_hold"), std::string::npos) << text;
  EXPECT_NE(text.find("3.000 s  inference_hold"), std::string::npos) << text;
  EXPECT_NE(text.find("3.500 s  inference_resumed"), std::string::npos) << text;
}

}  // namespace
}  // namespace lewam::control
