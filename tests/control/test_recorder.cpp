// Flight recorder (recorder.h): a record written and read back field by field; truncated / corrupt files refused;
// temporary names never listed; a full ring and failed writes drop and count without blocking; a rollout whose
// recorder never drains still runs its ticks; Policy::draw_noise() then infer() equals infer() with the built-in
// generator.
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <vector>

#include "fake_policy.h"
#include "lewam/control/fake_arm_system.h"
#include "lewam/control/recorder.h"
#include "lewam/format/weight_file.h"
#include "rollout_fixture.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;
namespace fs = std::filesystem;

namespace {

std::string fresh_dir(const char* name) {
  const std::string d = ::testing::TempDir() + "lewam_rec_" + name + "_" + std::to_string(::getpid());
  fs::remove_all(d);
  return d;
}

// A deterministic input: frames with row padding (stride > 3·width), guidance with 2 rows.
struct Input {
  static constexpr int W = 8, Hh = 6, H = 4, A = 3;
  std::vector<uint8_t> px[3];
  ImageView views[3];
  int64_t stamps[3] = {11, 22, 33};
  double state[14];
  std::vector<float> noise, actions, target;
  ChunkGuidance g;
  RecordInput in;
  explicit Input(uint32_t request) {
    for (int c = 0; c < 3; ++c) {
      const int stride = 3 * W + 5;
      px[c].resize(static_cast<size_t>(stride * Hh));
      for (size_t i = 0; i < px[c].size(); ++i) px[c][i] = static_cast<uint8_t>(i * 7 + c * 31 + request);
      views[c] = ImageView{px[c].data(), W, Hh, stride};
    }
    for (int i = 0; i < 14; ++i) state[i] = 0.1 * i - request;
    noise.resize(H * A);
    actions.resize(H * A);
    target.resize(H * A);
    for (int i = 0; i < H * A; ++i) {
      noise[i] = 0.5f * static_cast<float>(i) - 1.0f;
      actions[i] = 1.0f / static_cast<float>(i + 1) + static_cast<float>(request);
      target[i] = -static_cast<float>(i);
    }
    g.target = target.data();
    g.target_rows = 2;
    g.delay = 1;
    g.execution_horizon = 2;
    g.max_guidance_weight = 7.5f;
    in.request = request;
    in.task_id = 2;
    in.status = InferStatus::ok;
    in.views = views;
    in.camera_stamps_ns = stamps;
    in.state = state;
    in.noise = noise.data();
    in.guidance = &g;
    in.actions = actions.data();
    in.t_request_ns = 100;
    in.t_obs_ns = 90;
    in.t_start_ns = 110;
    in.t_ready_ns = 200;
    in.infer_total_ns = 85;
  }
};

RecorderOptions options(const std::string& dir, int slots, bool writer) {
  RecorderOptions o;
  o.dir = dir;
  o.slots = slots;
  o.max_width = 16;
  o.max_height = 12;
  o.horizon = Input::H;
  o.action_dim = Input::A;
  o.start_writer = writer;
  return o;
}

}  // namespace

TEST(Recorder, RoundTripKeepsEveryField) {
  const std::string dir = fresh_dir("roundtrip");
  auto r = Recorder::create(options(dir, 4, true));
  ASSERT_TRUE(r.is_ok()) << r.message();
  Input a(7);
  ASSERT_TRUE((*r)->try_record(a.in));
  (*r)->close();
  EXPECT_EQ((*r)->written(), 1u);
  EXPECT_EQ((*r)->dropped(), 0u);
  EXPECT_NE((*r)->summary_line().find("recorder: 1 written, 0 dropped"), std::string::npos) << (*r)->summary_line();
  std::ofstream(dir + "/.req-000008.lwr.tmp") << "partial";  // what a kill mid-write leaves
  auto files = list_records(dir);
  ASSERT_TRUE(files.is_ok()) << files.message();
  ASSERT_EQ(files->size(), 1u);
  EXPECT_EQ((*files)[0], dir + "/req-000007.lwr");
  auto rd = read_record((*files)[0]);
  ASSERT_TRUE(rd.is_ok()) << rd.message();
  const RecordData& d = *rd;
  EXPECT_EQ(d.request, 7u);
  EXPECT_EQ(d.task_id, 2);
  EXPECT_EQ(d.status, InferStatus::ok);
  EXPECT_EQ(d.horizon, Input::H);
  EXPECT_EQ(d.action_dim, Input::A);
  EXPECT_TRUE(d.have_state);
  EXPECT_TRUE(d.guidance_present);
  EXPECT_EQ(d.guide_rows, 2);
  EXPECT_EQ(d.guide_delay, 1);
  EXPECT_EQ(d.guide_execution_horizon, 2);
  EXPECT_EQ(d.guide_max_weight, 7.5f);
  EXPECT_EQ(d.t_request_ns, 100);
  EXPECT_EQ(d.t_obs_ns, 90);
  EXPECT_EQ(d.t_start_ns, 110);
  EXPECT_EQ(d.t_ready_ns, 200);
  EXPECT_EQ(d.infer_total_ns, 85);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(d.camera_stamps_ns[static_cast<size_t>(i)], a.stamps[i]);
  for (int i = 0; i < 14; ++i) EXPECT_EQ(d.state[static_cast<size_t>(i)], a.state[i]);
  EXPECT_EQ(d.noise, a.noise);
  EXPECT_EQ(d.actions, a.actions);
  EXPECT_EQ(d.guide_target, std::vector<float>(a.target.begin(), a.target.begin() + 2 * Input::A));
  for (int c = 0; c < 3; ++c) {
    ASSERT_EQ(d.width[static_cast<size_t>(c)], Input::W);
    ASSERT_EQ(d.height[static_cast<size_t>(c)], Input::Hh);
    for (int y = 0; y < Input::Hh; ++y)  // the padding is gone, the pixels are the same
      ASSERT_EQ(std::memcmp(d.frames[static_cast<size_t>(c)].data() + y * 3 * Input::W,
                            a.px[c].data() + y * a.views[c].stride_bytes, 3 * Input::W), 0);
  }
  // Unguided, no state: recorded as such (into the same folder: the earlier recording is replaced).
  RecorderOptions o2 = options(dir, 2, true);
  o2.overwrite = true;
  auto r2 = Recorder::create(o2);
  ASSERT_TRUE(r2.is_ok());
  Input b(9);
  b.in.guidance = nullptr;
  b.in.state = nullptr;
  ASSERT_TRUE((*r2)->try_record(b.in));
  (*r2)->close();
  auto rb = read_record(dir + "/req-000009.lwr");
  ASSERT_TRUE(rb.is_ok()) << rb.message();
  EXPECT_FALSE(rb->guidance_present);
  EXPECT_FALSE(rb->have_state);
  EXPECT_EQ(rb->guide_rows, 0);
  fs::remove_all(dir);
}

TEST(Recorder, TruncatedOrCorruptRecordIsRefused) {
  const std::string dir = fresh_dir("corrupt");
  auto r = Recorder::create(options(dir, 2, true));
  ASSERT_TRUE(r.is_ok()) << r.message();
  Input a(3);
  ASSERT_TRUE((*r)->try_record(a.in));
  (*r)->close();
  const std::string f = dir + "/req-000003.lwr";
  const auto size = fs::file_size(f);
  fs::copy_file(f, dir + "/copy.lwr");
  fs::resize_file(f, size - 10);
  auto t = read_record(f);
  ASSERT_FALSE(t.is_ok());
  EXPECT_NE(t.message().find("truncated"), std::string::npos) << t.message();
  EXPECT_NE(t.message().find(f), std::string::npos) << t.message();
  fs::resize_file(f, 30);
  EXPECT_FALSE(read_record(f).is_ok());
  {  // one flipped payload byte
    std::fstream c(dir + "/copy.lwr", std::ios::in | std::ios::out | std::ios::binary);
    c.seekp(static_cast<std::streamoff>(size - 5));
    c.put('\x5a');
  }
  auto k = read_record(dir + "/copy.lwr");
  ASSERT_FALSE(k.is_ok());
  EXPECT_NE(k.message().find("CRC32C"), std::string::npos) << k.message();
  fs::remove_all(dir);
}

TEST(Recorder, FullRingDropsAndCountsWithoutWaiting) {
  const std::string dir = fresh_dir("full");
  auto r = Recorder::create(options(dir, 2, /*writer=*/false));  // a disk that does not drain
  ASSERT_TRUE(r.is_ok()) << r.message();
  int accepted = 0;
  for (uint32_t i = 1; i <= 5; ++i) {
    Input a(i);
    accepted += (*r)->try_record(a.in) ? 1 : 0;
  }
  EXPECT_EQ(accepted, 2);
  EXPECT_EQ((*r)->dropped(), 3u);
  Input big(6);  // larger than the slots were sized for
  big.views[0].width = 20;
  big.views[0].stride_bytes = 60;
  big.px[0].resize(60 * Input::Hh);
  big.views[0].data = big.px[0].data();
  EXPECT_FALSE((*r)->try_record(big.in));
  EXPECT_EQ((*r)->dropped(), 4u);
  (*r)->start_writer();
  (*r)->close();
  EXPECT_EQ((*r)->written(), 2u);
  auto files = list_records(dir);
  ASSERT_TRUE(files.is_ok());
  EXPECT_EQ(files->size(), 2u);
  EXPECT_NE((*r)->summary_line().find("recorder: 2 written, 4 dropped"), std::string::npos) << (*r)->summary_line();
  fs::remove_all(dir);
}

TEST(Recorder, FailedWritesAreDroppedAndCounted) {
  // The directory vanishes under the recorder (as good as a full or failing disk: every open fails).
  const std::string dir = fresh_dir("vanished");
  auto r = Recorder::create(options(dir, 2, true));
  ASSERT_TRUE(r.is_ok()) << r.message();
  ASSERT_TRUE(fs::remove(dir));
  Input a(4);
  EXPECT_TRUE((*r)->try_record(a.in));  // accepted into the ring: the failure is the writer's
  (*r)->close();
  EXPECT_EQ((*r)->written(), 0u);
  EXPECT_EQ((*r)->write_failed(), 1u);
  EXPECT_EQ((*r)->dropped(), 1u);
  EXPECT_NE((*r)->summary_line().find("recorder: 0 written, 1 dropped"), std::string::npos) << (*r)->summary_line();
  EXPECT_NE((*r)->last_error().find(".req-000004.lwr.tmp: open"), std::string::npos) << (*r)->last_error();
}

TEST(Recorder, RolloutRunsItsTicksWhenTheRecorderNeverDrains) {
  const std::string dir = fresh_dir("rollout");
  FakePolicy policy(FakePolicyConfig{.latency_ns = 60 * 1'000'000});
  RecorderOptions o;
  o.dir = dir;
  o.slots = 1;
  o.max_width = 320;
  o.max_height = 240;
  o.horizon = policy.horizon();
  o.action_dim = policy.action_dim();
  o.start_writer = false;
  auto rec = Recorder::create(o);
  ASSERT_TRUE(rec.is_ok()) << rec.message();
  FakeArmSystem arm(FakeArmConfig{});
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(1.5);
  cfg.inference.recorder = rec->get();
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_GE(s.chunks_used, 3u);
  EXPECT_EQ((*rec)->accepted(), 1u);
  EXPECT_GE((*rec)->dropped(), 2u);
  fs::remove_all(dir);
}

namespace {

// A recording of `n` records (requests 1..n) with its final manifest, as lewam-run leaves it.
Manifest make_recording(const std::string& dir, uint32_t n) {
  auto r = Recorder::create(options(dir, 4, true));
  EXPECT_TRUE(r.is_ok()) << r.message();
  for (uint32_t i = 1; i <= n; ++i) {
    Input a(i);
    EXPECT_TRUE((*r)->try_record(a.in));
  }
  (*r)->close();
  Manifest m;
  m.weights_path = "w.lwm";
  m.recording_id = (*r)->recording_id();
  set_record_counts(**r, m);
  EXPECT_TRUE(write_manifest(dir, m).is_ok());
  return m;
}

// What lewam-replay does before it runs anything: read every record, then check_recording.
Status check_dir(const std::string& dir, bool partial, std::string* notes_out = nullptr) {
  auto m = read_manifest(dir);
  if (!m) return Status::error(m.message());
  auto files = list_records(dir);
  if (!files) return Status::error(files.message());
  std::vector<RecordData> records;
  for (const std::string& f : *files) {
    auto r = read_record(f);
    if (!r) return Status::error(r.message());
    records.push_back(std::move(*r));
  }
  std::string notes;
  Status s = check_recording(*m, records, partial, notes);
  if (notes_out) *notes_out = notes;
  return s;
}

std::string rec(const std::string& dir, int n) {
  char b[32];
  std::snprintf(b, sizeof(b), "/req-%06d.lwr", n);
  return dir + b;
}

// Sets header bytes [at, at + n) and recomputes the header CRC (a tamperer who knows the format).
void patch_header(const std::string& path, size_t at, const void* bytes, size_t n) {
  std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
  uint8_t h[kRecordHeaderBytes];
  f.read(reinterpret_cast<char*>(h), sizeof(h));
  std::memcpy(h + at, bytes, n);
  const uint32_t crc = format::crc32c(h, 60);
  std::memcpy(h + 60, &crc, 4);
  f.seekp(0);
  f.write(reinterpret_cast<const char*>(h), sizeof(h));
}

}  // namespace

TEST(Recorder, NonEmptyFolderIsRefusedUnlessOverwrite) {
  const std::string dir = fresh_dir("nonempty");
  make_recording(dir, 3);
  RecorderOptions o = options(dir, 2, true);
  auto refused = Recorder::create(o);
  ASSERT_FALSE(refused.is_ok());
  EXPECT_NE(refused.message().find("is not empty"), std::string::npos) << refused.message();
  EXPECT_NE(refused.message().find("--record-overwrite"), std::string::npos) << refused.message();
  std::ofstream(dir + "/notes.txt") << "kept";
  o.overwrite = true;
  auto r = Recorder::create(o);
  ASSERT_TRUE(r.is_ok()) << r.message();
  EXPECT_FALSE(fs::exists(rec(dir, 1)));  // the earlier records and manifest are gone, other files stay
  EXPECT_FALSE(fs::exists(dir + "/manifest.json"));
  EXPECT_TRUE(fs::exists(dir + "/notes.txt"));
  fs::remove_all(dir);
}

TEST(Recorder, TemporaryNamesNeverFollowALink) {
  const std::string dir = fresh_dir("link"), victim = fresh_dir("link_victim");
  std::ofstream(victim) << "precious";
  auto r = Recorder::create(options(dir, 2, true));
  ASSERT_TRUE(r.is_ok()) << r.message();
  fs::create_symlink(victim, dir + "/.req-000005.lwr.tmp");
  fs::create_symlink(victim, dir + "/.manifest.json.tmp");
  Input a(5);
  ASSERT_TRUE((*r)->try_record(a.in));
  (*r)->close();
  Manifest m;
  m.recording_id = (*r)->recording_id();
  ASSERT_TRUE(write_manifest(dir, m).is_ok());
  std::ifstream v(victim);
  std::string text;
  std::getline(v, text);
  EXPECT_EQ(text, "precious");
  EXPECT_TRUE(fs::is_regular_file(fs::symlink_status(rec(dir, 5))));
  EXPECT_TRUE(fs::is_regular_file(fs::symlink_status(dir + "/manifest.json")));
  EXPECT_TRUE(read_record(rec(dir, 5)).is_ok());
  fs::remove_all(dir);
  fs::remove(victim);
}

TEST(Recorder, WholeRecordingPassesAndEveryTamperingIsSeen) {
  const std::string dir = fresh_dir("whole"), work = fresh_dir("whole_work");
  const Manifest m = make_recording(dir, 4);
  EXPECT_EQ(m.records, 4);
  auto first = read_record(rec(dir, 1));
  ASSERT_TRUE(first.is_ok()) << first.message();
  EXPECT_EQ(first->recording_id, m.recording_id);
  EXPECT_EQ(first->sequence, 0u);
  EXPECT_EQ(read_record(rec(dir, 4))->sequence, 3u);
  ASSERT_TRUE(check_dir(dir, false).is_ok()) << check_dir(dir, false).message();
  auto variant = [&](const char* what, auto&& change, const char* expect) {
    fs::remove_all(work);
    fs::copy(dir, work);
    change();
    const Status s = check_dir(work, false);
    EXPECT_FALSE(s.is_ok()) << what;
    EXPECT_NE(s.message().find(expect), std::string::npos) << what << ": " << s.message();
  };
  variant("deleted", [&] { fs::remove(rec(work, 2)); }, "1 record(s) missing (sequence 1");
  variant("deleted last", [&] { fs::remove(rec(work, 4)); }, "missing (sequence 3");
  variant("renumbered", [&] { fs::rename(rec(work, 2), rec(work, 9)); }, "its name says 9");
  variant("duplicated", [&] { fs::copy_file(rec(work, 2), rec(work, 7)); }, "its name says 7");
  variant("swapped", [&] {
    fs::rename(rec(work, 2), work + "/x");
    fs::rename(rec(work, 3), rec(work, 2));
    fs::rename(work + "/x", rec(work, 3));
  }, "its name says 2");
  variant("duplicated, sequence kept", [&] {  // a copy edited to a new request number keeps its sequence
    fs::copy_file(rec(work, 2), rec(work, 7));
    std::fstream f(rec(work, 7), std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(kRecordHeaderBytes);
    const uint32_t req = 7;
    f.write(reinterpret_cast<const char*>(&req), 4);
  }, "CRC32C");
  variant("reserved byte", [&] {
    const uint8_t one = 1;
    patch_header(rec(work, 3), 57, &one, 1);
  }, "reserved header field not zero");
  variant("out of order", [&] {
    const uint64_t seq = 0;
    patch_header(rec(work, 3), 48, &seq, 8);
  }, "out of order");
  variant("foreign", [&] {
    uint8_t id[kRecordingIdBytes] = {1, 2, 3};
    patch_header(rec(work, 2), 32, id, sizeof(id));
  }, "from another recording");
  variant("unfinished", [&] {
    Manifest u = m;
    u.records = -1;
    ASSERT_TRUE(write_manifest(work, u).is_ok());
  }, "did not finish");
  // --partial: an unfinished recording with a record lost replays what is there and says so.
  fs::remove_all(work);
  fs::copy(dir, work);
  Manifest u = m;
  u.records = -1;
  ASSERT_TRUE(write_manifest(work, u).is_ok());
  fs::remove(rec(work, 2));
  std::string notes;
  ASSERT_TRUE(check_dir(work, true, &notes).is_ok());
  EXPECT_NE(notes.find("1 record(s) missing (sequence 1"), std::string::npos) << notes;
  EXPECT_NE(notes.find("did not finish"), std::string::npos) << notes;
  fs::remove_all(dir);
  fs::remove_all(work);
}

TEST(Recorder, ManifestIsReadStrictly) {
  const std::string dir = fresh_dir("manifest");
  const Manifest m = make_recording(dir, 1);
  auto good = read_manifest(dir);
  ASSERT_TRUE(good.is_ok()) << good.message();
  EXPECT_EQ(good->recording_id, m.recording_id);
  EXPECT_EQ(good->records, 1);
  std::ifstream in(dir + "/manifest.json");
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto with = [&](const std::string& from, const std::string& to, const char* expect) {
    std::string t = text;
    const size_t at = t.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    t.replace(at, from.size(), to);
    std::ofstream(dir + "/manifest.json", std::ios::trunc) << t;
    auto r = read_manifest(dir);
    ASSERT_FALSE(r.is_ok()) << to;
    EXPECT_NE(r.message().find(expect), std::string::npos) << to << ": " << r.message();
  };
  const std::string v = "\"version\": " + std::to_string(kRecordVersion);
  with(v, "\"version\": 4294967298", "version 4294967298");
  with(v, "\"version\": 3.0", "version 3.0");
  with(v, "\"version\": 1", "version 1 (this build reads 2..3)");
  with(v, v + ", \"version\": 2", "duplicate key \"version\"");
  with("\"task\": 0", "\"task\": 4294967296", "task: out of range");
  with("\"rtc\": false", "\"rtc\": 0", "rtc: wrong type");
  fs::remove(dir + "/manifest.json");
  ASSERT_EQ(::mkfifo((dir + "/manifest.json").c_str(), 0644), 0);
  auto fifo = read_manifest(dir);  // a blocking open would wait for a writer
  ASSERT_FALSE(fifo.is_ok());
  EXPECT_NE(fifo.message().find("is a FIFO"), std::string::npos) << fifo.message();
  fs::remove(dir + "/manifest.json");
  fs::create_directory(dir + "/manifest.json");
  EXPECT_NE(read_manifest(dir).message().find("is a directory"), std::string::npos);
  fs::remove(dir + "/manifest.json");
  EXPECT_NE(read_manifest(dir).message().find("missing"), std::string::npos);
  fs::remove_all(dir);
}

TEST(Recorder, RecordThatIsNoFileOrJunkIsRefusedCheaply) {
  const std::string dir = fresh_dir("junk");
  fs::create_directories(dir + "/req-000001.lwr");  // a directory reads as a failing stream
  auto d = read_record(dir + "/req-000001.lwr");
  ASSERT_FALSE(d.is_ok());
  EXPECT_NE(d.message().find("is a directory"), std::string::npos) << d.message();
  ASSERT_EQ(::mkfifo((dir + "/req-000002.lwr").c_str(), 0644), 0);
  auto f = read_record(dir + "/req-000002.lwr");  // a blocking open would wait for a writer
  ASSERT_FALSE(f.is_ok());
  EXPECT_NE(f.message().find("is a FIFO"), std::string::npos) << f.message();
  {  // 3 GiB of sparse zeros: the header is refused before anything else is read (never allocated)
    std::ofstream(dir + "/req-000003.lwr");
    fs::resize_file(dir + "/req-000003.lwr", uint64_t(3) << 30);
  }
  auto z = read_record(dir + "/req-000003.lwr");
  ASSERT_FALSE(z.is_ok());
  EXPECT_NE(z.message().find("magic"), std::string::npos) << z.message();
  fs::remove_all(dir);
}

TEST(Recorder, ManifestWithAPathJsonCannotHoldIsAnError) {
  const std::string dir = fresh_dir("utf8");
  fs::create_directories(dir);
  Manifest m;
  m.weights_path = "w\xff.lwm";  // JSON strings are UTF-8: dump() would throw
  const Status s = write_manifest(dir, m);
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("not valid UTF-8"), std::string::npos) << s.message();
  EXPECT_FALSE(fs::exists(dir + "/manifest.json"));
  EXPECT_FALSE(fs::exists(dir + "/.manifest.json.tmp"));
  fs::remove_all(dir);
}

#ifdef LEWAM_DEMO_LWM
TEST(Recorder, DrawNoiseThenInferEqualsTheBuiltInGenerator) {
  auto p1 = Policy::create(LEWAM_DEMO_LWM, PolicyOptions{.threads = 2, .noise_seed = 1234});
  auto p2 = Policy::create(LEWAM_DEMO_LWM, PolicyOptions{.threads = 2, .noise_seed = 1234});
  ASSERT_TRUE(p1.is_ok()) << p1.message();
  ASSERT_TRUE(p2.is_ok()) << p2.message();
  const size_t n = static_cast<size_t>((*p1)->horizon() * (*p1)->action_dim());
  std::vector<uint8_t> px(320 * 240 * 3);
  for (size_t i = 0; i < px.size(); ++i) px[i] = static_cast<uint8_t>((i * 13) ^ (i >> 7));
  const ImageView v{px.data(), 320, 240, 960};
  std::vector<float> noise(n), a(n), b(n);
  for (int call = 0; call < 3; ++call) {  // the generators stay in step across calls
    (*p1)->draw_noise(noise.data());
    ASSERT_EQ((*p1)->infer(v, v, v, 0, noise.data(), a.data()), InferStatus::ok);
    ASSERT_EQ((*p2)->infer(v, v, v, 0, nullptr, b.data()), InferStatus::ok);
    EXPECT_EQ(std::memcmp(a.data(), b.data(), n * sizeof(float)), 0) << "call " << call;
  }
  std::vector<float> again(n);
  (*p1)->draw_noise(again.data());
  EXPECT_NE(std::memcmp(again.data(), noise.data(), n * sizeof(float)), 0);  // it advances
}
#endif
