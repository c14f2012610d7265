// The flight recorder (lewam-run --record DIR): for every inference request, everything needed to re-run it
// bit-exactly (lewam-replay): the three camera frames exactly as the policy got them, the 14-D state, the task, the
// noise, the RTC guidance prefix and the chunk that came back, with the request's timing.
//
// The inference thread hands each record to try_record(): a copy into one of N slots preallocated at create()
// (sized for three frames of the largest size plus the fixed fields), never an allocation, never a wait — when every
// slot is still waiting for the disk the record is dropped and counted. A writer thread (SCHED_OTHER, nice +10)
// drains the slots, each record into one file DIR/req-NNNNNN.lwr (NNNNNN = the request number), written under the
// temporary name DIR/.req-NNNNNN.lwr.tmp, fsync'd and renamed: a process killed at any moment leaves every renamed
// record complete, and a partial one only under a temporary name that is never taken for a record. A write error
// (disk full, I/O error) drops that record and counts it; the control loop never sees the disk.
//
// A recording is one folder of one run: create() refuses a folder with anything in it (an earlier run's records would
// replay as part of this one) unless told to overwrite, which removes the earlier records and manifest first. Every
// record carries the recording's random 16-byte id (also in manifest.json) and its sequence number (0, 1, 2, ... in
// the order the records were accepted); the manifest, rewritten when the run ends, gives the count. A deleted,
// duplicated, renumbered, swapped or foreign record, or an unfinished recording, is thus visible to check_recording().
//
// Record file, version 3 (all integers and floats little-endian, IEEE-754); version 2 is read too:
//   [0, 64)    header: "LEWAMREC" u8[8], u32 version (2), u32 header_bytes (64), u64 payload_bytes,
//              u32 payload_crc32c (CRC32C of the payload), u32 reserved (0), u8[16] recording_id,
//              u64 sequence, u32 reserved (0), u32 header_crc32c (CRC32C of bytes [0, 60))
//   payload:   u32 request, i32 task, i32 infer_status, i32 horizon, i32 action_dim, i32 width[3], i32 height[3],
//              i32 have_state, i32 guidance_present, i32 guide_rows, i32 guide_delay, i32 guide_execution_horizon,
//              f32 guide_max_weight, i64 t_request_ns, i64 t_obs_ns, i64 t_start_ns, i64 t_ready_ns,
//              i64 camera_stamp_ns[3], i64 infer_total_ns, f64 state[14],
//              version 3 only: the world-model monitor's score of the previous chunk's prediction against this
//              record's observation: u32 monitor_flags (bit 0 scored, bit 1 comparable, the rest 0), i32 monitor_k,
//              i64 expected_offset_ns, i64 actual_offset_ns, f32 surprise, i32 map_h, i32 map_w (0 × 0: no map),
//              then (both versions) f32 noise[horizon × action_dim], f32 guide_target[guide_rows × action_dim],
//              f32 actions[horizon × action_dim], the frames head, left, right: u8 RGB, rows packed (w × 3),
//              version 3 only: f32 patch_map[map_h × map_w] (the per-patch surprise, row-major over the patch grid)
// Version 2 records (no monitor fields) read with scored = false; the manifest says which version the records are.
// A file whose size is not 64 + payload_bytes, whose CRCs or magic/version do not match, whose reserved fields are not
// zero, whose request number is not the one in its name, or whose sizes disagree is refused by read_record() with a
// message naming the file and the field. The header is checked before the payload is read.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "lewam/control/doorbell.h"
#include "lewam/policy.h"
#include "lewam/status.h"

namespace lewam::control {

constexpr uint32_t kRecordVersion = 3;     // written; versions 2 and 3 are read
constexpr uint32_t kRecordVersionMin = 2;
constexpr size_t kRecordingIdBytes = 16;
constexpr size_t kRecordHeaderBytes = 64;
constexpr int kRecordStateDim = 14;

struct RecorderOptions {
  std::string dir;            // created if missing (one level); must be writable and empty unless overwrite
  bool overwrite = false;     // an existing recording in dir: remove its records and manifest (other files stay)
  int slots = 8;              // records that may wait for the disk (1..64)
  int max_width = 640;        // largest frame accepted (a larger one is dropped and counted)
  int max_height = 480;
  int horizon = 0;            // the policy's
  int action_dim = 0;
  int nice = 10;              // the writer thread's nice value (SCHED_OTHER)
  int max_map_cells = 1024;   // largest per-patch surprise map accepted (the full model's is 16 × 16)
  bool start_writer = true;   // false: no writer until start_writer() (tests: a disk that never drains)
};

// What the inference thread knows about one request (all pointers into its own buffers; copied by try_record).
struct RecordInput {
  uint32_t request = 0;
  int task_id = 0;
  InferStatus status = InferStatus::ok;
  const ImageView* views = nullptr;      // [3] head, left, right
  const int64_t* camera_stamps_ns = nullptr;  // [3] (null: zeros)
  const double* state = nullptr;         // [14] measured state (null: not available)
  const float* noise = nullptr;          // [horizon × action_dim]
  const ChunkGuidance* guidance = nullptr;  // null or target_rows == 0: unguided
  const float* actions = nullptr;        // [horizon × action_dim] the chunk infer() returned
  int64_t t_request_ns = 0, t_obs_ns = 0, t_start_ns = 0, t_ready_ns = 0, infer_total_ns = 0;
  // World-model monitor: the previous chunk's prediction scored against this observation (scored = false: none).
  bool scored = false, comparable = false;
  int monitor_k = 0;
  int64_t expected_offset_ns = 0, actual_offset_ns = 0;
  float surprise = 0.0f;
  const float* patch_map = nullptr;  // [map_h × map_w] or null
  int map_h = 0, map_w = 0;
};

class Recorder {
 public:
  static Result<std::unique_ptr<Recorder>> create(const RecorderOptions& options);
  ~Recorder();  // close()
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  // Inference thread only (one producer). Copies the record into a free slot and wakes the writer; false when
  // the record was dropped (no free slot, or it does not fit the slot's sizes). Never blocks, never allocates.
  bool try_record(const RecordInput& in) noexcept;

  void start_writer();
  // Writes what is queued (when a writer runs), stops the writer and fsyncs the directory. Idempotent.
  void close();

  uint64_t accepted() const noexcept { return accepted_.load(std::memory_order_relaxed); }
  uint64_t written() const noexcept { return written_.load(std::memory_order_relaxed); }
  // Dropped for a full ring, an oversized record or a failed write, together.
  uint64_t dropped() const noexcept {
    return dropped_full_.load(std::memory_order_relaxed) + dropped_size_.load(std::memory_order_relaxed) +
           write_failed_.load(std::memory_order_relaxed);
  }
  uint64_t write_failed() const noexcept { return write_failed_.load(std::memory_order_relaxed); }
  uint64_t dropped_ring_full() const noexcept { return dropped_full_.load(std::memory_order_relaxed); }
  uint64_t dropped_too_large() const noexcept { return dropped_size_.load(std::memory_order_relaxed); }
  const std::string& last_error() const noexcept { return last_error_; }  // after close(): the first write error
  // "recorder: N written, M dropped (...)"
  std::string summary_line() const;
  const std::string& dir() const noexcept { return opt_.dir; }
  // The 16 random bytes every record carries, as 32 lowercase hex digits (the manifest's recording_id).
  const std::string& recording_id() const noexcept { return id_hex_; }

 private:
  Recorder() = default;
  struct Slot {
    std::unique_ptr<uint8_t[]> bytes;
    size_t size = 0;
    uint32_t request = 0;
  };
  void writer_main() noexcept;
  bool write_slot(Slot& s) noexcept;

  RecorderOptions opt_;
  size_t slot_capacity_ = 0;
  std::vector<Slot> slots_;
  std::atomic<uint64_t> head_{0}, tail_{0};  // head: producer, tail: writer
  std::atomic<uint64_t> accepted_{0}, written_{0}, dropped_full_{0}, dropped_size_{0}, write_failed_{0};
  std::atomic<bool> stop_{false};
  Doorbell bell_;
  std::thread writer_;
  int dir_fd_ = -1;
  std::string last_error_;
  uint8_t id_[kRecordingIdBytes] = {};
  std::string id_hex_;
};

// One record read back (owning copies).
struct RecordData {
  std::string recording_id;  // 32 hex digits
  uint64_t sequence = 0;
  uint32_t request = 0;
  int task_id = 0;
  InferStatus status = InferStatus::ok;
  int horizon = 0, action_dim = 0;
  std::array<int, 3> width{}, height{};
  bool have_state = false;
  bool guidance_present = false;
  int guide_rows = 0, guide_delay = 0, guide_execution_horizon = 0;
  float guide_max_weight = 0;
  int64_t t_request_ns = 0, t_obs_ns = 0, t_start_ns = 0, t_ready_ns = 0, infer_total_ns = 0;
  std::array<int64_t, 3> camera_stamps_ns{};
  std::array<double, kRecordStateDim> state{};
  std::vector<float> noise, guide_target, actions;
  std::array<std::vector<uint8_t>, 3> frames;  // RGB, rows packed
  uint32_t version = kRecordVersion;
  bool scored = false, comparable = false;     // version 2: false
  int monitor_k = 0;
  int64_t expected_offset_ns = 0, actual_offset_ns = 0;
  float surprise = 0.0f;
  int map_h = 0, map_w = 0;
  std::vector<float> patch_map;                // [map_h × map_w]

  ImageView view(int i) const {
    return ImageView{frames[static_cast<size_t>(i)].data(), width[static_cast<size_t>(i)],
                     height[static_cast<size_t>(i)], 3 * width[static_cast<size_t>(i)]};
  }
  ChunkGuidance guidance() const {
    ChunkGuidance g;
    g.target = guide_target.empty() ? nullptr : guide_target.data();
    g.target_rows = guide_rows;
    g.delay = guide_delay;
    g.execution_horizon = guide_execution_horizon;
    g.max_guidance_weight = guide_max_weight;
    return g;
  }
};

// Reads and verifies one record file (a regular file; magic, version, reserved fields, sizes, both CRCs, and the
// request number against a req-N.lwr name); the error names the file and the field.
Result<RecordData> read_record(const std::string& path);
// Record files of a directory (req-<digits>.lwr, temporary names excluded), sorted by request number.
Result<std::vector<std::string>> list_records(const std::string& dir);

// What manifest.json says about the run (written once at start by lewam-run; read by lewam-replay).
struct Manifest {
  std::string weights_path;
  uint64_t weights_bytes = 0;
  uint32_t weights_body_crc32c = 0;    // the .lwm header's CRC32C of everything after the header
  uint32_t weights_header_crc32c = 0;  // the .lwm header's own CRC32C
  std::string build;                   // build version (git describe at configure time)
  std::string isa;                     // kernels ISA path the run used
  std::string backend = "cpu";
  int threads = 0;
  std::string schedule;
  bool rtc = false;
  int task_id = 0;
  uint64_t noise_seed = 0;
  std::string ticks_file;              // the tick log (telemetry's ticks.csv), relative to the recording or absolute
  std::string recording_id;            // Recorder::recording_id()
  // Written when the run ends (absent while it runs, or when it was killed): sequence numbers handed out (records =
  // Recorder::accepted()), and the inferences not recorded (a full ring or an oversized frame: no sequence number;
  // a failed write: its sequence number is missing).
  int64_t records = -1;
  uint64_t dropped_ring_full = 0, dropped_too_large = 0, write_failed = 0;
};
// The build version compiled into this binary.
const char* recorder_build_version() noexcept;
// Reads the identity fields (size and the two CRCs) from a .lwm header; the error names the file.
Status read_weights_identity(const std::string& path, Manifest& m);
Status write_manifest(const std::string& dir, const Manifest& m);
Result<Manifest> read_manifest(const std::string& dir);
// The manifest's counts from a closed recorder (records, drops).
void set_record_counts(const Recorder& r, Manifest& m);

// Whether records (as list_records() ordered them, each read_record()-verified) are the whole recording m describes:
// every one carries m's recording id, sequence numbers rise with the request numbers, and (unless partial) the
// manifest has its final count and every sequence number 0..count-1 is there. partial accepts an unfinished
// recording or missing records and says in notes what is missing. The error names the record and what is wrong.
Status check_recording(const Manifest& m, const std::vector<RecordData>& records, bool partial, std::string& notes);

}  // namespace lewam::control
