// World-model monitor (monitor.h) and chunk screening (inference_worker.h): the offset k for sync and async
// schedules, the surprise score against hand-computed and PyTorch references, the split-conformal threshold and its
// file (strict JSON, weights checksum), calibration from three recordings, the recorder's version-3 fields (and
// version 2 still read), --monitor stop / hold / log in a rollout with synthetic features, and a chunk whose 20th
// target leaves the workspace refused before its first action.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>

#include "fake_policy.h"
#include "lewam/control/fake_arm_system.h"
#include "lewam/control/monitor.h"
#include "lewam/control/recorder.h"
#include "lewam/control/timing_plot.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "lewam/geometry/arm_geometry.h"
#include "rollout_fixture.h"
#include "../common/temp_files.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;
namespace fs = std::filesystem;
namespace geo = lewam::geometry;

namespace {

constexpr int64_t MS = 1'000'000;
constexpr int64_t P = 33'333'333;

std::string fresh_dir(const std::string& name) {
  const std::string d = ::testing::TempDir() + "lewam_mon_" + name + "_" + std::to_string(::getpid());
  fs::remove_all(d);
  fs::create_directories(d);
  lewam::test::remove_at_exit(d, true);
  return d;
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

// A file with only a .lwm header: the identity read_weights_identity() takes (size, body and header CRC fields).
std::string fake_weights(const std::string& dir, const char* name, uint32_t body_crc) {
  std::vector<uint8_t> h(format::kHeaderBytes, 0);
  std::memcpy(h.data(), format::kMagic.data(), format::kMagic.size());
  const uint64_t bytes = 4096 + body_crc % 7;
  std::memcpy(h.data() + format::hdr::file_bytes, &bytes, 8);
  std::memcpy(h.data() + format::hdr::body_crc, &body_crc, 4);
  const uint32_t hcrc = body_crc ^ 0x5a5a5a5au;
  std::memcpy(h.data() + format::hdr::header_crc, &hcrc, 4);
  const std::string path = dir + "/" + name;
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(h.data()), static_cast<std::streamsize>(h.size()));
  return path;
}

}  // namespace

// ---- offset choice ----

TEST(MonitorOffset, SyncIsTheExecutedStepsPlusTheSettle) {
  OffsetInputs in;
  in.sync = true;
  in.period_ns = P;
  in.execute_steps = 24;
  in.horizon = 32;
  in.settle_ns = 100 * MS;  // 24 P = 800 ms, + 100 ms = 900 ms = 27.0 periods
  OffsetChoice c = choose_offset(in);
  EXPECT_EQ(c.k, 27);
  EXPECT_EQ(c.expected_offset_ns, 24 * P + 100 * MS);
  in.settle_ns = 40 * MS;  // 840 ms = 25.2 periods -> 25
  EXPECT_EQ(choose_offset(in).k, 25);
  in.settle_ns = 60 * MS;  // 860 ms = 25.8 periods -> 26
  EXPECT_EQ(choose_offset(in).k, 26);
  in.settle_ns = 400 * MS;  // 1200 ms = 36 periods: clamped to the horizon
  EXPECT_EQ(choose_offset(in).k, 32);
  in.settle_ns = -20 * MS;  // the observation older than the end of the actions: 780 ms = 23.4 periods -> 23
  EXPECT_EQ(choose_offset(in).k, 23);
}

TEST(MonitorOffset, AsyncIsTheExpectedNextRequestOnTheTickGrid) {
  OffsetInputs in;
  in.period_ns = P;
  in.execute_steps = 24;
  in.horizon = 32;
  in.t_obs_ns = 0;
  in.t_ready_ns = 300 * MS;
  in.lead_ns = 250 * MS;    // p90 200 ms + margin 50 ms
  in.t_grid_ns = 10 * MS;   // ticks at 10 ms + n P
  in.obs_age_ns = 10 * MS;
  // The end 800 − 16.67 ms minus the lead: 533.33 ms; the first tick at or after it: 10 + 16 P = 543.33 ms;
  // the observation 10 ms older: 533.33 ms = 16.0 periods.
  OffsetChoice c = choose_offset(in);
  EXPECT_EQ(c.k, 16);
  EXPECT_NEAR(static_cast<double>(c.expected_offset_ns), 533.333e6, 1e3);
  // A chunk that arrives after that point: the request waits for the tick that sees it (700 ms -> 10 + 21 P =
  // 710 ms, observation 700 ms = 21 periods).
  in.t_ready_ns = 700 * MS;
  EXPECT_EQ(choose_offset(in).k, 21);
  // Without a grid the request is at the earliest time itself: 533.33 − 10 = 523.33 ms = 15.7 periods -> 16.
  in.t_ready_ns = 300 * MS;
  in.t_grid_ns = 0;
  EXPECT_EQ(choose_offset(in).k, 16);
  // A lead longer than the chunk: the request follows the arrival at once; k never drops below 1.
  in.t_ready_ns = 5 * MS;
  in.lead_ns = 5000 * MS;
  in.obs_age_ns = 0;
  EXPECT_EQ(choose_offset(in).k, 1);
}

TEST(MonitorOffset, ComparableWithinHalfATick) {
  EXPECT_TRUE(offset_comparable(16, 16 * P, P));
  EXPECT_TRUE(offset_comparable(16, 16 * P + P / 2, P));
  EXPECT_TRUE(offset_comparable(16, 16 * P - P / 2, P));
  EXPECT_FALSE(offset_comparable(16, 16 * P + P / 2 + 1, P));
  EXPECT_FALSE(offset_comparable(16, 15 * P, P));
}

TEST(MonitorOffset, SyncCandidatesAlternateAroundTheExpectedK) {
  int ks[kMaxMonitorCandidates] = {};
  ASSERT_EQ(candidate_offsets(26, 32, 3, ks), 3);
  EXPECT_EQ(ks[0], 26);
  EXPECT_EQ(ks[1], 27);
  EXPECT_EQ(ks[2], 25);
  ASSERT_EQ(candidate_offsets(26, 32, 5, ks), 5);
  EXPECT_EQ(ks[3], 28);
  EXPECT_EQ(ks[4], 24);
  // At the horizon: no repeats, the candidates continue below.
  ASSERT_EQ(candidate_offsets(32, 32, 3, ks), 3);
  EXPECT_EQ(ks[0], 32);
  EXPECT_EQ(ks[1], 31);
  EXPECT_EQ(ks[2], 30);
  // A horizon of 2 has two offsets only; n is clamped to 1..kMaxMonitorCandidates.
  EXPECT_EQ(candidate_offsets(1, 2, 5, ks), 2);
  EXPECT_EQ(candidate_offsets(5, 32, 0, ks), 1);
  EXPECT_EQ(candidate_offsets(5, 32, 99, ks), kMaxMonitorCandidates);
}

TEST(MonitorOffset, TheNearestCandidateIsScored) {
  const int ks[3] = {26, 27, 25};
  EXPECT_EQ(nearest_candidate(ks, 3, 26 * P, P), 0);
  EXPECT_EQ(nearest_candidate(ks, 3, 27 * P + P / 3, P), 1);
  EXPECT_EQ(nearest_candidate(ks, 3, 20 * P, P), 2);   // far below: the lowest, and not comparable
  EXPECT_FALSE(offset_comparable(ks[2], 20 * P, P));
  EXPECT_EQ(nearest_candidate(ks, 3, 26 * P + P / 2, P), 0);  // a tie goes to the first (the expected k)
  EXPECT_EQ(nearest_candidate(ks, 0, 26 * P, P), -1);
}

// ---- score ----

TEST(MonitorScore, HandComputedPerPatchL1) {
  // predicted 0; observed ±(p mod 4)/2 alternating over the channels: every channel of patch p differs by (p mod 4)/2,
  // so the map is (p mod 4)/2 and the score its mean over 16 patches, (0 + 0.5 + 1 + 1.5)/4 = 0.75.
  const int Pn = 16, D = 6;
  std::vector<float> pred(Pn * D, 0.0f), obs(Pn * D);
  for (int p = 0; p < Pn; ++p) {
    for (int c = 0; c < D; ++c) obs[p * D + c] = (c % 2 ? -1.0f : 1.0f) * 0.5f * static_cast<float>(p % 4);
  }
  std::vector<float> map(Pn, -1.0f);
  EXPECT_DOUBLE_EQ(surprise_score(pred.data(), obs.data(), Pn, D, map.data()), 0.75);
  for (int p = 0; p < Pn; ++p) EXPECT_FLOAT_EQ(map[p], 0.5f * static_cast<float>(p % 4)) << p;
  EXPECT_DOUBLE_EQ(surprise_score(obs.data(), obs.data(), Pn, D, nullptr), 0.0);
}

TEST(MonitorScore, MatchesTorchL1Loss) {
  // The reference: /usr/bin/python3 with torch 1.13,
  //   p = arange(16)[:, None]; c = arange(8)[None, :]
  //   pred = (((p*7 + c*3) % 11) - 5).float() * 0.125; obs = (((p*5 + c*2) % 13) - 6).float() * 0.0625
  //   F.l1_loss(pred, obs) -> 0.37158203125; (pred - obs).abs().mean(-1)[3] -> 0.5, [10] -> 0.4921875
  const int Pn = 16, D = 8;
  std::vector<float> pred(Pn * D), obs(Pn * D);
  for (int p = 0; p < Pn; ++p) {
    for (int c = 0; c < D; ++c) {
      pred[p * D + c] = static_cast<float>((p * 7 + c * 3) % 11 - 5) * 0.125f;
      obs[p * D + c] = static_cast<float>((p * 5 + c * 2) % 13 - 6) * 0.0625f;
    }
  }
  std::vector<float> map(Pn);
  EXPECT_NEAR(surprise_score(pred.data(), obs.data(), Pn, D, map.data()), 0.37158203125, 1e-7);
  EXPECT_NEAR(map[3], 0.5f, 1e-7f);
  EXPECT_NEAR(map[10], 0.4921875f, 1e-7f);
}

TEST(MonitorScore, NonFiniteGivesNaN) {
  std::vector<float> a(8, 0.0f), b(8, 0.0f);
  b[5] = NAN;
  EXPECT_TRUE(std::isnan(surprise_score(a.data(), b.data(), 2, 4, nullptr)));
  b[5] = INFINITY;
  EXPECT_TRUE(std::isnan(surprise_score(a.data(), b.data(), 2, 4, nullptr)));
  EXPECT_TRUE(std::isnan(surprise_score(nullptr, b.data(), 2, 4, nullptr)));
}

// ---- conformal threshold and its file ----

TEST(MonitorConformal, RankIsCeilNPlusOneTimesOneMinusAlpha) {
  auto t = conformal_threshold({0.3, 0.1, 0.2}, 0.25);  // ceil(4 * 0.75) = 3: the largest
  ASSERT_TRUE(t.is_ok()) << t.message();
  EXPECT_DOUBLE_EQ(t->threshold, 0.3);
  EXPECT_EQ(t->rank, 3u);
  t = conformal_threshold({0.3, 0.1, 0.2}, 0.5);  // ceil(2) = 2
  ASSERT_TRUE(t.is_ok());
  EXPECT_DOUBLE_EQ(t->threshold, 0.2);
  std::vector<double> nine(9);
  for (int i = 0; i < 9; ++i) nine[i] = 9 - i;
  t = conformal_threshold(nine, 0.1);  // ceil(10 * 0.9) = 9 of 9
  ASSERT_TRUE(t.is_ok());
  EXPECT_DOUBLE_EQ(t->threshold, 9.0);
  nine.pop_back();
  t = conformal_threshold(nine, 0.1);  // 8 rollouts: ceil(8.1) = 9 > 8
  ASSERT_FALSE(t.is_ok());
  EXPECT_NE(t.message().find("needs at least 9 calibration rollouts, got 8"), std::string::npos) << t.message();
  EXPECT_FALSE(conformal_threshold({}, 0.5).is_ok());
  EXPECT_FALSE(conformal_threshold({0.1, NAN}, 0.5).is_ok());
  EXPECT_FALSE(conformal_threshold({0.1}, 0.0).is_ok());
  EXPECT_FALSE(conformal_threshold({0.1}, 1.0).is_ok());
}

TEST(MonitorThresholdFile, RoundTripAndRefusals) {
  const std::string dir = fresh_dir("file");
  const std::string wa = fake_weights(dir, "a.lwm", 0x1234abcdu), wb = fake_weights(dir, "b.lwm", 0x0badf00du);
  Manifest ma;
  ASSERT_TRUE(read_weights_identity(wa, ma).is_ok());
  MonitorThreshold t;
  t.threshold = 0.125;
  t.alpha = 0.25;
  t.calibration_rollouts = 3;
  t.rank = 3;
  t.weights_bytes = ma.weights_bytes;
  t.weights_body_crc32c = ma.weights_body_crc32c;
  t.weights_header_crc32c = ma.weights_header_crc32c;
  const std::string path = dir + "/threshold.json";
  ASSERT_TRUE(write_monitor_threshold(path, t).is_ok());
  auto back = read_monitor_threshold(path);
  ASSERT_TRUE(back.is_ok()) << back.message();
  EXPECT_DOUBLE_EQ(back->threshold, 0.125);
  EXPECT_EQ(back->weights_body_crc32c, 0x1234abcdu);
  EXPECT_TRUE(check_threshold_weights(*back, wa).is_ok());
  const Status other = check_threshold_weights(*back, wb);
  ASSERT_FALSE(other.is_ok());
  EXPECT_NE(other.message().find("another weight file"), std::string::npos) << other.message();

  auto refused = [&](const std::string& text, const char* why) {
    write_text(path, text);
    auto r = read_monitor_threshold(path);
    EXPECT_FALSE(r.is_ok()) << text;
    if (!r.is_ok()) {
      EXPECT_NE(r.message().find(why), std::string::npos) << r.message();
      EXPECT_NE(r.message().find(path), std::string::npos) << r.message();
    }
  };
  const std::string w = R"("weights": {"bytes": 4096, "body_crc32c": "1234abcd", "header_crc32c": "00000000"})";
  const std::string head = R"({"format": "lewam-monitor-threshold", "version": 1, "score": "surprise_l1_rollout_max", )";
  refused(head + R"("threshold": 0.1, "threshold": 9, "alpha": 0.1, "calibration_rollouts": 9, "rank": 9, )" + w + "}",
          "duplicate key");
  refused(head + R"("threshold": 0.1, "alpha": 0.1, "calibration_rollouts": 9, "rank": 9})", "weights: missing");
  refused(head + R"("threshold": 0.1, "alpha": 0.1, "calibration_rollouts": 9, "rank": 9, "weights": {"bytes": 4096, "header_crc32c": "00000000"}})",
          "body_crc32c: missing");
  refused(head + R"("threshold": "0.1", "alpha": 0.1, "calibration_rollouts": 9, "rank": 9, )" + w + "}", "threshold");
  refused(head + R"("threshold": -1, "alpha": 0.1, "calibration_rollouts": 9, "rank": 9, )" + w + "}", "threshold");
  refused(R"({"format": "lewam-monitor-threshold", "version": 1, "threshold": 0.1})", "score");
  refused("{\"format\": \"lewam-monitor-threshold\", ", "not valid JSON");
  refused("[]", "expected a JSON object");
}

// ---- recorder version 3 and calibration ----

namespace {

// One recording of `scores.size()` records (request i+1, comparable where score >= 0), made with weights w.
void make_recording(const std::string& dir, const std::string& w, const std::vector<float>& scores) {
  const int W = 4, H = 3, Hz = 2, A = 14;
  RecorderOptions o;
  o.dir = dir;
  o.max_width = W;
  o.max_height = H;
  o.horizon = Hz;
  o.action_dim = A;
  auto rec = Recorder::create(o);
  ASSERT_TRUE(rec.is_ok()) << rec.message();
  std::vector<uint8_t> px(W * H * 3, 77);
  ImageView views[3] = {{px.data(), W, H, 3 * W}, {px.data(), W, H, 3 * W}, {px.data(), W, H, 3 * W}};
  std::vector<float> noise(Hz * A, 0.0f), actions(Hz * A, 0.5f), map(4);
  for (size_t i = 0; i < scores.size(); ++i) {
    RecordInput in;
    in.request = static_cast<uint32_t>(i + 1);
    in.views = views;
    in.noise = noise.data();
    in.actions = actions.data();
    in.scored = i > 0;  // the first inference has no prediction to score
    in.comparable = scores[i] >= 0;
    in.surprise = std::fabs(scores[i]);
    in.monitor_k = 16;
    in.expected_offset_ns = 16 * P;
    in.actual_offset_ns = 16 * P + 1000;
    for (int c = 0; c < 4; ++c) map[static_cast<size_t>(c)] = in.surprise * static_cast<float>(c);
    in.patch_map = map.data();
    in.map_h = in.map_w = 2;
    ASSERT_TRUE((*rec)->try_record(in));
  }
  (*rec)->close();
  Manifest m;
  ASSERT_TRUE(read_weights_identity(w, m).is_ok());
  m.weights_path = w;
  m.recording_id = (*rec)->recording_id();
  set_record_counts(**rec, m);
  ASSERT_TRUE(write_manifest(dir, m).is_ok());
}

}  // namespace

TEST(MonitorRecorder, Version3KeepsTheScoreAndTheMap) {
  const std::string base = fresh_dir("rec3");
  const std::string w = fake_weights(base, "w.lwm", 0x11111111u);
  make_recording(base + "/r", w, {0.0f, 0.25f, -0.5f});
  auto names = list_records(base + "/r");
  ASSERT_TRUE(names.is_ok());
  ASSERT_EQ(names->size(), 3u);
  auto r0 = read_record((*names)[0]);
  ASSERT_TRUE(r0.is_ok()) << r0.message();
  EXPECT_EQ(r0->version, kRecordVersion);
  EXPECT_FALSE(r0->scored);
  EXPECT_TRUE(r0->patch_map.empty());
  auto r1 = read_record((*names)[1]);
  ASSERT_TRUE(r1.is_ok()) << r1.message();
  EXPECT_TRUE(r1->scored);
  EXPECT_TRUE(r1->comparable);
  EXPECT_EQ(r1->monitor_k, 16);
  EXPECT_EQ(r1->actual_offset_ns, 16 * P + 1000);
  EXPECT_FLOAT_EQ(r1->surprise, 0.25f);
  ASSERT_EQ(r1->patch_map.size(), 4u);
  EXPECT_FLOAT_EQ(r1->patch_map[3], 0.75f);
  auto r2 = read_record((*names)[2]);
  ASSERT_TRUE(r2.is_ok());
  EXPECT_TRUE(r2->scored);
  EXPECT_FALSE(r2->comparable);
  // The map over the canvas (a 2 × 2 grid here).
  const std::string png = base + "/map.png";
  ASSERT_TRUE(write_monitor_map(*r1, CanvasConfig{}, png).is_ok());
  EXPECT_GT(fs::file_size(png), 1000u);
  EXPECT_FALSE(write_monitor_map(*r0, CanvasConfig{}, png).is_ok());  // no map there
}

TEST(MonitorRecorder, Version2RecordsStillRead) {
  // A version-3 record rewritten as version 2: the monitor fields (36 bytes after the fixed ones) and the map cut
  // out, the version and both CRCs recomputed. It reads back with scored = false and the same chunk.
  const std::string base = fresh_dir("rec2");
  const std::string w = fake_weights(base, "w.lwm", 0x22222222u);
  make_recording(base + "/r", w, {0.0f});
  auto names = list_records(base + "/r");
  ASSERT_TRUE(names.is_ok());
  std::ifstream f((*names)[0], std::ios::binary);
  std::vector<uint8_t> b((std::istreambuf_iterator<char>(f)), {});
  const size_t fixed2 = 4 * 16 + 4 + 8 * 8 + 8 * 14;
  const size_t at = kRecordHeaderBytes + fixed2;
  b.erase(b.begin() + static_cast<long>(at), b.begin() + static_cast<long>(at + 36));
  const uint32_t v2 = 2;
  std::memcpy(b.data() + 8, &v2, 4);
  const uint64_t payload = b.size() - kRecordHeaderBytes;
  std::memcpy(b.data() + 16, &payload, 8);
  const uint32_t pcrc = format::crc32c(b.data() + kRecordHeaderBytes, payload);
  std::memcpy(b.data() + 24, &pcrc, 4);
  const uint32_t hcrc = format::crc32c(b.data(), 60);
  std::memcpy(b.data() + 60, &hcrc, 4);
  std::ofstream((*names)[0], std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
  auto r = read_record((*names)[0]);
  ASSERT_TRUE(r.is_ok()) << r.message();
  EXPECT_EQ(r->version, 2u);
  EXPECT_FALSE(r->scored);
  ASSERT_EQ(r->actions.size(), 28u);
  EXPECT_FLOAT_EQ(r->actions[27], 0.5f);
}

TEST(MonitorCalibration, ThreeRecordingsGiveAThresholdBoundToTheirWeights) {
  const std::string base = fresh_dir("cal");
  const std::string wa = fake_weights(base, "a.lwm", 0xaaaa0001u), wb = fake_weights(base, "b.lwm", 0xbbbb0002u);
  make_recording(base + "/r1", wa, {0.0f, 0.10f, 0.30f, -9.0f});  // -9: not comparable, never counted
  make_recording(base + "/r2", wa, {0.0f, 0.20f, 0.15f});
  make_recording(base + "/r3", wa, {0.0f, 0.05f, 0.25f});
  const std::vector<std::string> dirs = {base + "/r1", base + "/r2", base + "/r3"};
  // Per-rollout maxima 0.30, 0.20, 0.25; alpha 0.25: rank ceil(4 * 0.75) = 3 -> 0.30.
  auto c = calibrate_from_recordings(dirs, 0.25);
  ASSERT_TRUE(c.is_ok()) << c.message();
  EXPECT_FLOAT_EQ(static_cast<float>(c->threshold.threshold), 0.30f);
  EXPECT_EQ(c->threshold.calibration_rollouts, 3u);
  EXPECT_EQ(c->comparable[0], 2u);
  // alpha 0.5: rank 2 -> 0.25.
  c = calibrate_from_recordings(dirs, 0.5);
  ASSERT_TRUE(c.is_ok());
  EXPECT_FLOAT_EQ(static_cast<float>(c->threshold.threshold), 0.25f);
  const std::string file = base + "/threshold.json";
  ASSERT_TRUE(write_monitor_threshold(file, c->threshold).is_ok());
  auto t = read_monitor_threshold(file);
  ASSERT_TRUE(t.is_ok()) << t.message();
  EXPECT_TRUE(check_threshold_weights(*t, wa).is_ok());
  EXPECT_FALSE(check_threshold_weights(*t, wb).is_ok());  // another weight file: refused
  // Too few rollouts for alpha 0.1 (needs 9).
  auto few = calibrate_from_recordings(dirs, 0.1);
  ASSERT_FALSE(few.is_ok());
  EXPECT_NE(few.message().find("needs at least 9"), std::string::npos) << few.message();
  // A recording of other weights among them.
  make_recording(base + "/r4", wb, {0.0f, 0.1f});
  auto mixed = calibrate_from_recordings({base + "/r1", base + "/r4"}, 0.5);
  ASSERT_FALSE(mixed.is_ok());
  EXPECT_NE(mixed.message().find("another weight file"), std::string::npos) << mixed.message();
  // A recording without one comparable score.
  make_recording(base + "/r5", wa, {0.0f, -0.1f});
  auto none = calibrate_from_recordings({base + "/r1", base + "/r5"}, 0.5);
  ASSERT_FALSE(none.is_ok());
  EXPECT_NE(none.message().find("no comparable"), std::string::npos) << none.message();
}

// ---- the monitor in a rollout (synthetic features: every score is |predicted − observed|) ----

namespace {

FakeArmConfig arm_at(const hal::DualVector& q) {
  FakeArmConfig c;
  c.initial = q;
  return c;
}

FakePolicyConfig world_model_policy() {
  FakePolicyConfig pc;
  pc.latency_ns = 60 * MS;
  pc.world_model = true;
  pc.predicted_value = 0.0f;
  pc.observed_value = 0.5f;  // every score 0.5
  return pc;
}

}  // namespace

TEST(MonitorRollout, StopBelowTheScoresStopsWithinOneChunk) {
  FakePolicy policy(world_model_policy());
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(20.0);
  cfg.stop_mode = hal::StopMode::rest;
  cfg.inference.monitor.mode = MonitorMode::stop;
  cfg.inference.monitor.threshold = 0.25;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::monitor);
  EXPECT_EQ(rep->shutdown_mode, hal::StopMode::rest);  // the configured stop sequence ran
  EXPECT_TRUE(rep->shutdown_status.is_ok()) << rep->shutdown_status.message();
  EXPECT_FALSE(arm.streaming());
  EXPECT_GE(s.monitor_over, 1u);
  const WatchdogEvent* over = find_event(s, WatchdogEventKind::monitor_over);
  ASSERT_NE(over, nullptr);
  EXPECT_FLOAT_EQ(over->score, 0.5f);
  EXPECT_FLOAT_EQ(over->threshold, 0.25f);
  const WatchdogEvent* stop = find_event(s, WatchdogEventKind::stop);
  ASSERT_NE(stop, nullptr);
  EXPECT_EQ(stop->reason, StopReason::monitor);
  // Within one chunk of the score: the stop tick follows the score by less than one chunk's execution (E ticks).
  EXPECT_LT(stop->t_ns - over->reference_ns, 24 * P);
  EXPECT_GE(stop->t_ns, over->reference_ns);
  // The first score needs two chunks (a prediction, then the next observation): the stop comes early in the run.
  EXPECT_LT(s.stop_after_start_s, 6.0);
  EXPECT_GT(policy.futures(), 0u);
}

TEST(MonitorRollout, LogScoresEveryChunkAndMostAreComparable) {
  FakePolicy policy(world_model_policy());
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  const std::string dir = fresh_dir("log");
  RolloutConfig cfg = short_config(4.0);
  cfg.loop.schedule = ScheduleMode::async;
  cfg.inference.monitor.mode = MonitorMode::log;
  cfg.inference.monitor.threshold = 0.25;
  cfg.telemetry_dir = dir;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);  // log never reacts
  EXPECT_GE(s.monitor_scored, 3u);
  // The offset choice predicts the next async observation within half a tick for most chunks on this machine.
  EXPECT_GE(s.monitor_scored - s.monitor_not_comparable, s.monitor_scored / 2) << s.to_text();
  EXPECT_EQ(s.monitor_over, s.monitor_scored - s.monitor_not_comparable);
  EXPECT_NE(find_event(s, WatchdogEventKind::monitor_over), nullptr);
  EXPECT_GT(policy.last_k(), 0);
  std::ifstream f(dir + "/chunks.csv");
  std::string header, row;
  std::getline(f, header);
  EXPECT_NE(header.find("monitor_k,monitor_expected_ms,monitor_actual_ms,surprise,comparable,over_threshold"),
            std::string::npos);
  bool scored_row = false;
  while (std::getline(f, row)) scored_row = scored_row || row.find(",0.5,") != std::string::npos;
  EXPECT_TRUE(scored_row);
}

// Async with E = 10 (333 ms chunks) and a 100 ms inference: the next request is due about 50 ms after a chunk is
// ready (its end less p90 + 50 ms), so a 300 ms future pass cannot end before it. It is skipped and counted, and the
// arms never wait: running it would delay every request by ~250 ms and hold the arms ~170 ms per chunk.
TEST(MonitorRollout, AsyncSkipsAFuturePassThatWouldDelayTheNextRequest) {
  FakePolicyConfig pc = world_model_policy();
  pc.latency_ns = 100 * MS;
  pc.future_latency_ns = 300 * MS;
  FakePolicy policy(pc);
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(3.0);
  cfg.loop.schedule = ScheduleMode::async;
  cfg.execute_steps = 10;
  cfg.inference.monitor.mode = MonitorMode::log;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_GE(s.chunks_published, 10u);
  EXPECT_GE(s.monitor_skipped + 1, s.chunks_published);  // every one (the warm-up's pass measured the duration)
  EXPECT_EQ(s.monitor_scored, 0u);
  EXPECT_EQ(policy.futures(), 2u);  // the warm-up's two only
  EXPECT_LT(s.hold_ticks, 10u);  // the wait for the first chunk only (of 90 ticks)
  EXPECT_EQ(s.chunks_skipped, 0u);
  EXPECT_NE(s.to_text().find("future passes skipped"), std::string::npos);
}

TEST(MonitorRollout, SyncOffsetsFollowTheMeasuredSettle) {
  FakePolicy policy(world_model_policy());
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  const std::string dir = fresh_dir("sync");
  RolloutConfig cfg = short_config(6.0);
  cfg.loop.schedule = ScheduleMode::sync;
  cfg.inference.monitor.mode = MonitorMode::log;
  cfg.telemetry_dir = dir;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  ASSERT_GE(s.monitor_scored, 3u);
  // The first sync score uses a one-period settle guess; from the second on the measured settle: comparable, but for
  // a settle one tick longer or shorter than the previous cycle's (the fake arm's feedback thread, late under load,
  // moves the settle by a tick: seen once in CI), which the half-tick rule marks not comparable.
  EXPECT_GE(s.monitor_scored - s.monitor_not_comparable, s.monitor_scored - 2) << s.to_text();
  EXPECT_EQ(s.monitor_over, 0u);  // no threshold: nothing is over
  // k: the executed steps (24) plus the measured settle (the hold less the frame's age, at most settle_max 0.3 s).
  EXPECT_GE(policy.last_k(), 23);
  EXPECT_LE(policy.last_k(), 24 + 10);
}

TEST(MonitorRollout, SyncScoresTheCandidateNearestToTheEncodedFrame) {
  FakePolicyConfig pc = world_model_policy();
  pc.predicted_per_k = 0.01f;  // surprise = 0.5 − 0.01·k: each score says which k it used
  pc.observed_value = 0.5f;
  FakePolicy policy(pc);
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  const std::string dir = fresh_dir("cand");
  RolloutConfig cfg = short_config(6.0);
  cfg.loop.schedule = ScheduleMode::sync;
  cfg.inference.monitor.mode = MonitorMode::log;
  cfg.inference.monitor.sync_candidates = 3;
  cfg.telemetry_dir = dir;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  ASSERT_GE(s.monitor_scored, 3u);
  // Three passes per chunk (60 ms inference, 0.8 s of execution: time for all), the last published one's too.
  EXPECT_GE(policy.futures(), 3 * s.monitor_scored);
  EXPECT_GE(s.monitor_scored - s.monitor_not_comparable, s.monitor_scored - 1) << s.to_text();
  // Every scored row: its surprise is the one of the k it reports, and that k is the candidate nearest to the actual
  // offset (within half a period when comparable).
  std::ifstream f(dir + "/chunks.csv");
  std::string row;
  std::getline(f, row);
  int rows = 0;
  while (std::getline(f, row)) {
    std::vector<std::string> col;
    std::stringstream ss(row);
    for (std::string x; std::getline(ss, x, ',');) col.push_back(x);
    if (col.size() < 16 || col[10].empty()) continue;
    const int k = std::stoi(col[10]);
    const double actual_ms = std::stod(col[12]), surprise = std::stod(col[13]);
    EXPECT_NEAR(surprise, 0.5 - 0.01 * k, 1e-5) << row;
    if (col[14] == "1") {
      EXPECT_LE(std::fabs(actual_ms - k * 1000.0 / 30.0), 1000.0 / 60.0 + 1e-3) << row;
    }
    ++rows;
  }
  EXPECT_EQ(static_cast<uint64_t>(rows), s.monitor_scored);
}

TEST(MonitorRollout, HoldLatchesTheArmsUntilTheEnd) {
  FakePolicy policy(world_model_policy());
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(4.0);
  cfg.inference.monitor.mode = MonitorMode::hold;
  cfg.inference.monitor.threshold = 0.25;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);  // held, not stopped; no inference-overdue stop
  EXPECT_TRUE(s.monitor_held);
  EXPECT_NE(find_event(s, WatchdogEventKind::monitor_hold), nullptr);
  EXPECT_EQ(find_event(s, WatchdogEventKind::inference_hold), nullptr);
}

TEST(MonitorRollout, AMonitorWithoutAWorldModelIsAStartUpError) {
  FakePolicy policy;  // no world model
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(1.0);
  cfg.inference.monitor.mode = MonitorMode::log;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_FALSE(rep.is_ok());
  EXPECT_NE(rep.message().find("no world-model head"), std::string::npos) << rep.message();
}

// ---- chunk screening ----

TEST(ChunkScreening, AChunkWhose20thTargetLeavesTheWorkspaceIsRefusedBeforeItsFirstAction) {
  const geo::GeometryConfig gc;
  FakePolicyConfig pc;
  pc.latency_ns = 40 * MS;
  pc.bad_row_after = 0;  // every chunk
  pc.bad_row = 19;
  pc.bad_row_target = FakePolicyConfig{}.base;
  pc.bad_row_target[1] = 2.6;  // left shoulder forward, elbow open, wrist down: into the table
  pc.bad_row_target[2] = -0.3;
  pc.bad_row_target[4] = 1.2;
  geo::JointVector ql, qr;
  for (int j = 0; j < 6; ++j) {
    ql[j] = pc.bad_row_target[static_cast<size_t>(j)];
    qr[j] = pc.bad_row_target[static_cast<size_t>(7 + j)];
  }
  ASSERT_FALSE(geo::ArmGeometry(gc).check(ql, qr).ok());
  FakePolicy policy(pc);
  FakeArmSystem arm(arm_at(pc.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  const std::string dir = fresh_dir("screen");
  RolloutConfig cfg = short_config(2.0);
  cfg.safety.geometry = gc;
  cfg.telemetry_dir = dir;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_GE(s.chunks_screened, 1u);
  EXPECT_EQ(s.chunks_used, 0u);          // not one of them reached the loop
  EXPECT_EQ(s.actions_executed, 0u);     // so not even its first action ran
  EXPECT_EQ(s.safety_geometry, 0u);      // nothing was left for the tick-level check to find
  for (size_t i = 0; i < 14; ++i) EXPECT_NEAR(arm.last_command()[i], pc.base[i], 1e-9) << i;  // the arms held
  const WatchdogEvent* e = find_event(s, WatchdogEventKind::chunk_screened);
  ASSERT_NE(e, nullptr);
  EXPECT_EQ(e->target_row, 19);
  EXPECT_EQ(e->arm, 0);
  std::ifstream f(dir + "/chunks.csv");
  std::string text((std::istreambuf_iterator<char>(f)), {});
  EXPECT_NE(text.find(",screened,"), std::string::npos);
}

// Sync: a screened-out chunk is asked for again with a fresh overdue bound, so one refused chunk costs one more
// inference of holding, not the rollout (a bound below two inferences would otherwise run out while the second one
// runs, as the default 2 × p90 does once the settle and the tick grid are added).
TEST(ChunkScreening, ASyncRolloutAsksAgainAfterAScreenedChunk) {
  FakePolicyConfig pc;
  pc.latency_ns = 250 * MS;
  pc.bad_row_after = 3;  // one chunk in the middle of the rollout (call 0 is the warm-up)
  pc.bad_row_until = 4;
  pc.bad_row = 5;
  pc.bad_row_target = FakePolicyConfig{}.base;
  pc.bad_row_target[1] = 2.6;  // into the table, as above
  pc.bad_row_target[2] = -0.3;
  pc.bad_row_target[4] = 1.2;
  for (const int retries : {2, 0}) {  // 0: the wait keeps its first bound, which runs out during the re-request
    FakePolicy policy(pc);
    FakeArmSystem arm(arm_at(pc.base));
    ASSERT_TRUE(arm.start().is_ok());
    auto cams = synthetic_cameras();
    ASSERT_TRUE(cams);
    RolloutConfig cfg = short_config(3.5);
    cfg.safety.geometry = geo::GeometryConfig{};
    cfg.loop.schedule = ScheduleMode::sync;
    cfg.loop.max_screen_retries = retries;
    cfg.watchdog.inference_stop_after_ns = 300 * MS;  // the sync wait bound: max(0.3 s, 1.5 × p90) = 375 ms
    cfg.watchdog.sync_wait_p90_factor = 1.5;
    Rollout r(policy, arm, *cams, cfg);
    auto rep = run_with(r);
    ASSERT_TRUE(rep.is_ok()) << rep.message();
    const Summary& s = rep->summary;
    std::printf("max_screen_retries %d:\n%s", retries, s.to_text().c_str());
    EXPECT_EQ(s.chunks_screened, 1u);
    if (retries > 0) {
      EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
      EXPECT_GE(s.chunks_used, 3u);
    } else {
      EXPECT_EQ(s.stop_reason, StopReason::inference_overdue);
    }
  }
}

TEST(ChunkScreening, NonFiniteChunksAreRefusedWhole) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 60 * MS});
  policy.nan_after(0);
  FakeArmSystem arm(arm_at(FakePolicyConfig{}.base));
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(1.0));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_GE(rep->summary.chunks_screened, 1u);
  EXPECT_EQ(rep->summary.safety_non_finite, 0u);
  EXPECT_EQ(arm.rejected(), 0u);
}
