#include "lewam/control/recorder.h"

#include <dirent.h>
#include <fcntl.h>
#include <pthread.h>
#include <sched.h>
#include <sys/random.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <type_traits>
#include <new>

#include <nlohmann/json.hpp>

#include "lewam/control/realtime.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "lewam/regular_file.h"
#include "lewam/strict_json.h"

#ifndef LEWAM_BUILD_VERSION
#define LEWAM_BUILD_VERSION "unknown"
#endif

static_assert(std::endian::native == std::endian::little, "the record format is little-endian");

namespace lewam::control {
namespace {

constexpr char kMagic[8] = {'L', 'E', 'W', 'A', 'M', 'R', 'E', 'C'};
constexpr size_t kMetaBytes2 = 4 * 16 + 4 + 8 * 8 + 8 * kRecordStateDim;  // version 2's fixed payload fields
constexpr size_t kMonitorBytes = 4 + 4 + 8 + 8 + 4 + 4 + 4;                  // version 3's monitor fields
constexpr size_t kMetaBytes = kMetaBytes2 + kMonitorBytes;
constexpr int kMaxDim = 1 << 14;

// Sequential little-endian writer into a preallocated buffer (the caller checked the size).
struct Put {
  uint8_t* p;
  template <class T>
  void v(T x) noexcept {
    std::memcpy(p, &x, sizeof(T));
    p += sizeof(T);
  }
  void bytes(const void* src, size_t n) noexcept {
    if (n) std::memcpy(p, src, n);
    p += n;
  }
};

struct Get {
  const uint8_t* p;
  const uint8_t* end;
  bool ok = true;
  template <class T>
  T v() noexcept {
    T x{};
    if (static_cast<size_t>(end - p) < sizeof(T)) {
      ok = false;
      return x;
    }
    std::memcpy(&x, p, sizeof(T));
    p += sizeof(T);
    return x;
  }
  bool bytes(void* dst, size_t n) noexcept {
    if (static_cast<size_t>(end - p) < n) return ok = false;
    if (n) std::memcpy(dst, p, n);
    p += n;
    return true;
  }
};

size_t frames_bytes(int w, int h) { return static_cast<size_t>(w) * static_cast<size_t>(h) * 3; }

std::string errno_text() { return std::strerror(errno); }

bool write_all(int fd, const uint8_t* p, size_t n) noexcept {
  while (n > 0) {
    const ssize_t k = ::write(fd, p, n);
    if (k < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    p += k;
    n -= static_cast<size_t>(k);
  }
  return true;
}

// "req-<digits>.lwr" → request number.
bool record_name(const char* name, uint64_t& number) {
  const size_t n = std::strlen(name);
  if (n < 9 || std::strncmp(name, "req-", 4) != 0 || std::strcmp(name + n - 4, ".lwr") != 0) return false;
  uint64_t v = 0;
  for (size_t i = 4; i < n - 4; ++i) {
    if (name[i] < '0' || name[i] > '9' || v > (UINT64_MAX - 9) / 10) return false;
    v = v * 10 + static_cast<uint64_t>(name[i] - '0');
  }
  number = v;
  return true;
}

std::string hex_bytes(const uint8_t* b, size_t n) {
  std::string s;
  char d[3];
  for (size_t i = 0; i < n; ++i) {
    std::snprintf(d, sizeof(d), "%02x", b[i]);
    s += d;
  }
  return s;
}

// Record files, their temporaries and the manifest: what a recording consists of.
bool recording_file(const char* name) {
  uint64_t n = 0;
  if (record_name(name, n)) return true;
  const size_t len = std::strlen(name);
  if (len > 5 && std::strcmp(name + len - 4, ".tmp") == 0 && name[0] == '.') {
    const std::string inner(name + 1, len - 5);
    if (record_name(inner.c_str(), n) || inner == "manifest.json") return true;
  }
  return std::strcmp(name, "manifest.json") == 0;
}

// An existing folder may hold a recording only when it is empty, or when overwrite removes the earlier recording.
Status prepare_dir(int dir_fd, const RecorderOptions& o) {
  const int scan = ::dup(dir_fd);
  DIR* d = scan >= 0 ? ::fdopendir(scan) : nullptr;
  if (!d) {
    if (scan >= 0) ::close(scan);
    return Status::error("recorder: cannot list " + o.dir + ": " + errno_text());
  }
  std::vector<std::string> others, earlier;
  while (dirent* e = ::readdir(d)) {
    if (std::strcmp(e->d_name, ".") == 0 || std::strcmp(e->d_name, "..") == 0) continue;
    (recording_file(e->d_name) ? earlier : others).emplace_back(e->d_name);
  }
  ::closedir(d);
  if (others.empty() && earlier.empty()) return Status::ok();
  if (!o.overwrite) {
    const std::string& example = earlier.empty() ? others.front() : earlier.front();
    return Status::error("recorder: " + o.dir + " is not empty (" + std::to_string(others.size() + earlier.size()) +
                         " entries, e.g. '" + example +
                         "'): an earlier run's records would replay as part of this one; name a new folder or pass "
                         "--record-overwrite");
  }
  for (const std::string& n : earlier) {
    if (::unlinkat(dir_fd, n.c_str(), 0) != 0 && errno != ENOENT)
      return Status::error("recorder: cannot remove the earlier " + o.dir + "/" + n + ": " + errno_text());
  }
  return Status::ok();
}

void random_id(uint8_t* id) {
  if (::getrandom(id, kRecordingIdBytes, 0) == static_cast<ssize_t>(kRecordingIdBytes)) return;
  // No entropy source: time and pid still tell one run from the next.
  uint64_t x = static_cast<uint64_t>(mono_ns()) ^ (static_cast<uint64_t>(::getpid()) << 40);
  for (size_t i = 0; i < kRecordingIdBytes; ++i) {
    x += 0x9E3779B97F4A7C15ull;
    uint64_t z = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    id[i] = static_cast<uint8_t>((z ^ (z >> 31)) >> 24);
  }
}

// Creates dir/name exclusively (no link at the name is followed), writes n bytes, fsyncs and renames it to final.
// On failure the temporary is removed and why names the step and errno.
bool write_file_atomically(int dir_fd, const char* tmp, const char* final_name, const uint8_t* p, size_t n,
                           const char*& what, int& err) noexcept {
  ::unlinkat(dir_fd, tmp, 0);  // a kill mid-write leaves one; a planted link is removed, never followed
  const int fd = ::openat(dir_fd, tmp, O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0644);
  bool ok = fd >= 0;
  what = "open";
  err = ok ? 0 : errno;
  if (ok && !write_all(fd, p, n)) ok = false, what = "write", err = errno;
  if (ok && ::fsync(fd) != 0) ok = false, what = "fsync", err = errno;
  if (fd >= 0 && ::close(fd) != 0 && ok) ok = false, what = "close", err = errno;
  if (ok && ::renameat(dir_fd, tmp, dir_fd, final_name) != 0) ok = false, what = "rename", err = errno;
  if (!ok && fd >= 0) ::unlinkat(dir_fd, tmp, 0);
  return ok;
}

}  // namespace

const char* recorder_build_version() noexcept { return LEWAM_BUILD_VERSION; }

Result<std::unique_ptr<Recorder>> Recorder::create(const RecorderOptions& o) {
  if (o.dir.empty()) return Status::error("recorder: empty directory name");
  if (o.slots < 1 || o.slots > 64) return Status::error("recorder: slots " + std::to_string(o.slots) + " outside 1..64");
  if (o.max_width < 1 || o.max_height < 1 || o.max_width > kMaxDim || o.max_height > kMaxDim)
    return Status::error("recorder: frame size outside 1.." + std::to_string(kMaxDim));
  if (o.horizon < 1 || o.horizon > 4096 || o.action_dim < 1 || o.action_dim > 4096)
    return Status::error("recorder: horizon/action_dim outside 1..4096");
  if (::mkdir(o.dir.c_str(), 0755) != 0 && errno != EEXIST)
    return Status::error("recorder: cannot create " + o.dir + ": " + errno_text());
  const int fd = ::open(o.dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return Status::error("recorder: cannot open " + o.dir + ": " + errno_text());
  if (Status s = prepare_dir(fd, o); !s) {
    ::close(fd);
    return s;
  }
  std::unique_ptr<Recorder> r(new Recorder());
  r->opt_ = o;
  r->dir_fd_ = fd;
  random_id(r->id_);
  r->id_hex_ = hex_bytes(r->id_, kRecordingIdBytes);
  const size_t ha = static_cast<size_t>(o.horizon) * static_cast<size_t>(o.action_dim) * sizeof(float);
  r->slot_capacity_ = kRecordHeaderBytes + kMetaBytes + 3 * ha + 3 * frames_bytes(o.max_width, o.max_height) +
                      static_cast<size_t>(std::max(o.max_map_cells, 0)) * sizeof(float);
  r->slots_.resize(static_cast<size_t>(o.slots));
  for (Slot& s : r->slots_) {
    s.bytes.reset(new uint8_t[r->slot_capacity_]);
    std::memset(s.bytes.get(), 0, r->slot_capacity_);  // touch every page now, not in the inference thread
  }
  if (o.start_writer) r->start_writer();
  return r;
}

Recorder::~Recorder() {
  close();
  if (dir_fd_ >= 0) ::close(dir_fd_);
}

void Recorder::start_writer() {
  if (writer_.joinable()) return;
  stop_.store(false);
  writer_ = std::thread([this] { writer_main(); });
}

void Recorder::close() {
  stop_.store(true, std::memory_order_release);
  bell_.ring();
  if (writer_.joinable()) writer_.join();
  if (dir_fd_ >= 0) ::fsync(dir_fd_);
}

namespace {

// What one record holds and its payload size; fits is false for a record the slots cannot take (a missing array, a
// frame larger than the recorder was created for).
struct RecordLayout {
  bool fits = false, guided = false, map = false;
  int rows = 0;                       // guidance target rows
  size_t ha = 0, cells = 0, payload = 0;
};

RecordLayout record_layout(const RecordInput& in, int H, int A, int max_width, int max_height) noexcept {
  RecordLayout l;
  l.guided = in.guidance && in.guidance->target_rows > 0 && in.guidance->target;
  l.rows = l.guided ? std::clamp(in.guidance->target_rows, 0, H) : 0;
  size_t frame_total = 0;
  l.fits = in.views && in.noise && in.actions;
  for (int i = 0; l.fits && i < 3; ++i) {
    const ImageView& v = in.views[i];
    l.fits = v.data && v.width > 0 && v.height > 0 && v.width <= max_width && v.height <= max_height &&
             v.stride_bytes >= 3 * v.width;
    if (l.fits) frame_total += frames_bytes(v.width, v.height);
  }
  l.ha = static_cast<size_t>(H) * static_cast<size_t>(A);
  l.map = in.scored && in.patch_map && in.map_h > 0 && in.map_w > 0;
  l.cells = l.map ? static_cast<size_t>(in.map_h) * static_cast<size_t>(in.map_w) : 0;
  l.payload = kMetaBytes + (2 * l.ha + static_cast<size_t>(l.rows) * static_cast<size_t>(A) + l.cells) * sizeof(float) +
              frame_total;
  return l;
}

// The payload's fixed-size fields (kMetaBytes; docs/deployment.md "Flight recorder" lists them in this order).
void put_meta(Put& w, const RecordInput& in, const RecordLayout& l, int H, int A) noexcept {
  const bool guided = l.guided;
  w.v<uint32_t>(in.request);
  w.v<int32_t>(in.task_id);
  w.v<int32_t>(static_cast<int32_t>(in.status));
  w.v<int32_t>(H);
  w.v<int32_t>(A);
  for (int i = 0; i < 3; ++i) w.v<int32_t>(in.views[i].width);
  for (int i = 0; i < 3; ++i) w.v<int32_t>(in.views[i].height);
  w.v<int32_t>(in.state ? 1 : 0);
  w.v<int32_t>(guided ? 1 : 0);
  w.v<int32_t>(l.rows);
  w.v<int32_t>(guided ? in.guidance->delay : 0);
  w.v<int32_t>(guided ? in.guidance->execution_horizon : 0);
  w.v<float>(guided ? in.guidance->max_guidance_weight : 0.0f);
  w.v<int64_t>(in.t_request_ns);
  w.v<int64_t>(in.t_obs_ns);
  w.v<int64_t>(in.t_start_ns);
  w.v<int64_t>(in.t_ready_ns);
  for (int i = 0; i < 3; ++i) w.v<int64_t>(in.camera_stamps_ns ? in.camera_stamps_ns[i] : 0);
  w.v<int64_t>(in.infer_total_ns);
  for (int i = 0; i < kRecordStateDim; ++i) w.v<double>(in.state ? in.state[i] : 0.0);
  w.v<uint32_t>((in.scored ? 1u : 0u) | (in.scored && in.comparable ? 2u : 0u));
  w.v<int32_t>(in.scored ? in.monitor_k : 0);
  w.v<int64_t>(in.scored ? in.expected_offset_ns : 0);
  w.v<int64_t>(in.scored ? in.actual_offset_ns : 0);
  w.v<float>(in.scored ? in.surprise : 0.0f);
  w.v<int32_t>(l.map ? in.map_h : 0);
  w.v<int32_t>(l.map ? in.map_w : 0);
}

// The payload's arrays: noise, guidance target, actions, the three frames as packed RGB rows, the surprise map.
void put_arrays(Put& w, const RecordInput& in, const RecordLayout& l, int A) noexcept {
  w.bytes(in.noise, l.ha * sizeof(float));
  if (l.rows > 0) w.bytes(in.guidance->target, static_cast<size_t>(l.rows) * static_cast<size_t>(A) * sizeof(float));
  w.bytes(in.actions, l.ha * sizeof(float));
  for (int i = 0; i < 3; ++i) {
    const ImageView& v = in.views[i];
    for (int y = 0; y < v.height; ++y) w.bytes(v.data + static_cast<size_t>(y) * static_cast<size_t>(v.stride_bytes),
                                               static_cast<size_t>(v.width) * 3);
  }
  if (l.cells) w.bytes(in.patch_map, l.cells * sizeof(float));
}

}  // namespace

bool Recorder::try_record(const RecordInput& in) noexcept {
  const int H = opt_.horizon, A = opt_.action_dim;
  const RecordLayout l = record_layout(in, H, A, opt_.max_width, opt_.max_height);
  if (!l.fits || kRecordHeaderBytes + l.payload > slot_capacity_) {
    dropped_size_.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  const uint64_t h = head_.load(std::memory_order_relaxed);
  if (h - tail_.load(std::memory_order_acquire) >= slots_.size()) {
    dropped_full_.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  Slot& s = slots_[h % slots_.size()];
  Put w{s.bytes.get()};
  // Header: magic, version and sizes now; the CRCs are the writer's (off this thread).
  w.bytes(kMagic, 8);
  w.v<uint32_t>(kRecordVersion);
  w.v<uint32_t>(static_cast<uint32_t>(kRecordHeaderBytes));
  w.v<uint64_t>(l.payload);
  w.v<uint32_t>(0);  // payload CRC: the writer's
  w.v<uint32_t>(0);  // reserved
  w.bytes(id_, kRecordingIdBytes);
  w.v<uint64_t>(accepted_.load(std::memory_order_relaxed));  // sequence: one producer, so no race on the count
  std::memset(w.p, 0, 8);  // reserved, header CRC (the writer's)
  w.p = s.bytes.get() + kRecordHeaderBytes;
  put_meta(w, in, l, H, A);
  put_arrays(w, in, l, A);
  s.size = kRecordHeaderBytes + l.payload;
  s.request = in.request;
  head_.store(h + 1, std::memory_order_release);
  accepted_.fetch_add(1, std::memory_order_relaxed);
  bell_.ring();
  return true;
}

void Recorder::writer_main() noexcept {
  // Below everything that matters: SCHED_OTHER whatever the creating thread had, niced.
  sched_param sp{};
  pthread_setschedparam(pthread_self(), SCHED_OTHER, &sp);
  setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), opt_.nice);
  uint32_t seen = bell_.value();
  for (;;) {
    const uint64_t t = tail_.load(std::memory_order_relaxed);
    if (t == head_.load(std::memory_order_acquire)) {
      if (stop_.load(std::memory_order_acquire)) {
        if (t == head_.load(std::memory_order_acquire)) break;  // drained
        continue;
      }
      seen = bell_.wait(seen, 100'000'000);
      continue;
    }
    Slot& s = slots_[t % slots_.size()];
    if (write_slot(s))
      written_.fetch_add(1, std::memory_order_relaxed);
    else
      write_failed_.fetch_add(1, std::memory_order_relaxed);
    tail_.store(t + 1, std::memory_order_release);
  }
}

bool Recorder::write_slot(Slot& s) noexcept {
  uint8_t* b = s.bytes.get();
  const uint32_t pcrc = format::crc32c(b + kRecordHeaderBytes, s.size - kRecordHeaderBytes);
  std::memcpy(b + 24, &pcrc, 4);
  const uint32_t hcrc = format::crc32c(b, 60);
  std::memcpy(b + 60, &hcrc, 4);
  char tmp[64], name[64];
  std::snprintf(tmp, sizeof(tmp), ".req-%06u.lwr.tmp", s.request);
  std::snprintf(name, sizeof(name), "req-%06u.lwr", s.request);
  const char* what = "open";
  int err = 0;
  const bool ok = write_file_atomically(dir_fd_, tmp, name, b, s.size, what, err);
  if (!ok && last_error_.empty()) {
    try {
      last_error_ = opt_.dir + "/" + tmp + ": " + what + ": " + std::strerror(err);
    } catch (...) {
    }
  }
  return ok;
}

std::string Recorder::summary_line() const {
  char line[256];
  std::snprintf(line, sizeof(line),
                "recorder: %llu written, %llu dropped (%llu ring full, %llu too large, %llu write errors)",
                static_cast<unsigned long long>(written()), static_cast<unsigned long long>(dropped()),
                static_cast<unsigned long long>(dropped_full_.load()),
                static_cast<unsigned long long>(dropped_size_.load()),
                static_cast<unsigned long long>(write_failed_.load()));
  std::string s = line;
  if (!last_error_.empty()) s += "; first write error: " + last_error_;
  return s;
}

namespace {

// The 64-byte header of a record: checked before anything else is read (a junk or huge file costs 64 bytes).
Status check_header(const uint8_t* b, uint64_t file_bytes, uint64_t& payload, uint32_t& pcrc, uint32_t& version,
                    const std::function<Status(const std::string&)>& bad) {
  if (std::memcmp(b, kMagic, 8) != 0) return bad("not a LeWAM record (magic)");
  uint32_t hbytes, hcrc, reserved0, reserved1;
  std::memcpy(&version, b + 8, 4);
  std::memcpy(&hbytes, b + 12, 4);
  std::memcpy(&payload, b + 16, 8);
  std::memcpy(&pcrc, b + 24, 4);
  std::memcpy(&reserved0, b + 28, 4);
  std::memcpy(&reserved1, b + 56, 4);
  std::memcpy(&hcrc, b + 60, 4);
  if (format::crc32c(b, 60) != hcrc) return bad("header CRC32C mismatch (corrupt header)");
  if (version < kRecordVersionMin || version > kRecordVersion)
    return bad("version " + std::to_string(version) + " (this build reads " + std::to_string(kRecordVersionMin) + ".." +
               std::to_string(kRecordVersion) + ")");
  if (hbytes != kRecordHeaderBytes) return bad("header_bytes " + std::to_string(hbytes));
  if (reserved0 != 0 || reserved1 != 0) return bad("reserved header field not zero");
  if (payload != file_bytes - kRecordHeaderBytes)
    return bad("truncated: payload_bytes says " + std::to_string(payload) + ", the file holds " +
               std::to_string(file_bytes - kRecordHeaderBytes));
  return Status::ok();
}

// Version 3's monitor fields (after the fixed ones); a version 2 record has none.
Status parse_monitor_fields(Get& g, RecordData& r, const std::function<Status(const std::string&)>& bad) {
  if (r.version < 3) return Status::ok();
  const uint32_t flags = g.v<uint32_t>();
  r.monitor_k = g.v<int32_t>();
  r.expected_offset_ns = g.v<int64_t>();
  r.actual_offset_ns = g.v<int64_t>();
  r.surprise = g.v<float>();
  r.map_h = g.v<int32_t>();
  r.map_w = g.v<int32_t>();
  if (!g.ok) return bad("payload shorter than its fixed fields");
  if (flags & ~3u) return bad("monitor_flags " + std::to_string(flags) + " (unknown bits)");
  r.scored = (flags & 1u) != 0;
  r.comparable = (flags & 2u) != 0;
  if ((flags & 2u) && !r.scored) return bad("monitor_flags: comparable without scored");
  if (r.map_h < 0 || r.map_w < 0 || r.map_h > 256 || r.map_w > 256 || (r.map_h == 0) != (r.map_w == 0))
    return bad("map size " + std::to_string(r.map_h) + " x " + std::to_string(r.map_w) + " outside 0..256");
  if (!r.scored && (r.map_h != 0 || r.monitor_k != 0)) return bad("monitor fields set on an unscored record");
  return Status::ok();
}

// The fixed payload fields and the arrays after them.
Status parse_payload(Get& g, RecordData& r, const std::function<Status(const std::string&)>& bad) {
  r.request = g.v<uint32_t>();
  r.task_id = g.v<int32_t>();
  const int32_t st = g.v<int32_t>();
  r.horizon = g.v<int32_t>();
  r.action_dim = g.v<int32_t>();
  for (int& w : r.width) w = g.v<int32_t>();
  for (int& h : r.height) h = g.v<int32_t>();
  r.have_state = g.v<int32_t>() != 0;
  r.guidance_present = g.v<int32_t>() != 0;
  r.guide_rows = g.v<int32_t>();
  r.guide_delay = g.v<int32_t>();
  r.guide_execution_horizon = g.v<int32_t>();
  r.guide_max_weight = g.v<float>();
  r.t_request_ns = g.v<int64_t>();
  r.t_obs_ns = g.v<int64_t>();
  r.t_start_ns = g.v<int64_t>();
  r.t_ready_ns = g.v<int64_t>();
  for (auto& s : r.camera_stamps_ns) s = g.v<int64_t>();
  r.infer_total_ns = g.v<int64_t>();
  for (double& x : r.state) x = g.v<double>();
  if (Status s = parse_monitor_fields(g, r, bad); !s) return s;
  if (!g.ok) return bad("payload shorter than its fixed fields");
  if (st < 0 || st > static_cast<int32_t>(InferStatus::backend_failed)) return bad("infer_status " + std::to_string(st));
  r.status = static_cast<InferStatus>(st);
  if (r.horizon < 1 || r.horizon > 4096 || r.action_dim < 1 || r.action_dim > 4096)
    return bad("horizon/action_dim outside 1..4096");
  if (r.guide_rows < 0 || r.guide_rows > r.horizon) return bad("guide_rows " + std::to_string(r.guide_rows));
  for (size_t i = 0; i < 3; ++i) {
    if (r.width[i] < 1 || r.width[i] > kMaxDim || r.height[i] < 1 || r.height[i] > kMaxDim)
      return bad("frame " + std::to_string(i) + " size outside 1.." + std::to_string(kMaxDim));
  }
  const size_t ha = static_cast<size_t>(r.horizon) * static_cast<size_t>(r.action_dim);
  size_t need = (2 * ha + static_cast<size_t>(r.guide_rows) * static_cast<size_t>(r.action_dim)) * sizeof(float);
  for (size_t i = 0; i < 3; ++i) need += frames_bytes(r.width[i], r.height[i]);
  const size_t cells = static_cast<size_t>(r.map_h) * static_cast<size_t>(r.map_w);
  need += cells * sizeof(float);
  if (static_cast<size_t>(g.end - g.p) != need)
    return bad("payload size disagrees with its horizon, action_dim, guide_rows, frame and map sizes");
  r.noise.resize(ha);
  r.guide_target.resize(static_cast<size_t>(r.guide_rows) * static_cast<size_t>(r.action_dim));
  r.actions.resize(ha);
  g.bytes(r.noise.data(), ha * sizeof(float));
  g.bytes(r.guide_target.data(), r.guide_target.size() * sizeof(float));
  g.bytes(r.actions.data(), ha * sizeof(float));
  for (size_t i = 0; i < 3; ++i) {
    r.frames[i].resize(frames_bytes(r.width[i], r.height[i]));
    g.bytes(r.frames[i].data(), r.frames[i].size());
  }
  r.patch_map.resize(cells);
  g.bytes(r.patch_map.data(), cells * sizeof(float));
  return Status::ok();
}

// A record's payload is at most three 16384² RGB frames plus the arrays; anything larger is not one.
constexpr uint64_t kMaxPayloadBytes = uint64_t(1) << 31;

}  // namespace

Result<RecordData> read_record(const std::string& path) {
  const std::function<Status(const std::string&)> bad = [&](const std::string& why) {
    return Status::error(path + ": " + why);
  };
  uint64_t size = 0;
  std::string why;
  const int fd = open_regular_file(path, size, why);
  if (fd < 0) return bad(why);
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  if (size < kRecordHeaderBytes)
    return bad("truncated: " + std::to_string(size) + " bytes, the header alone is " +
               std::to_string(kRecordHeaderBytes));
  uint8_t header[kRecordHeaderBytes];
  if (!read_exact(fd, header, sizeof(header), why)) return bad(why);
  uint64_t payload = 0;
  uint32_t pcrc = 0;
  uint32_t version = 0;
  if (Status s = check_header(header, size, payload, pcrc, version, bad); !s) return s;
  if (payload > kMaxPayloadBytes) return bad("payload of " + std::to_string(payload) + " bytes is larger than any record");
  std::vector<uint8_t> body;
  try {
    body.resize(static_cast<size_t>(payload));
  } catch (const std::bad_alloc&) {
    return bad("no memory for a payload of " + std::to_string(payload) + " bytes");
  }
  if (!read_exact(fd, body.data(), body.size(), why)) return bad(why);
  if (format::crc32c(body.data(), body.size()) != pcrc) return bad("payload CRC32C mismatch (corrupt record)");
  RecordData r;
  r.version = version;
  r.recording_id = hex_bytes(header + 32, kRecordingIdBytes);
  std::memcpy(&r.sequence, header + 48, 8);
  Get g{body.data(), body.data() + body.size()};
  if (Status s = parse_payload(g, r, bad); !s) return s;
  const size_t slash = path.find_last_of('/');
  const std::string base = slash == std::string::npos ? path : path.substr(slash + 1);
  if (uint64_t n = 0; record_name(base.c_str(), n) && n != r.request)
    return bad("holds request " + std::to_string(r.request) + ", its name says " + std::to_string(n) +
               " (renamed or edited)");
  return r;
}

Result<std::vector<std::string>> list_records(const std::string& dir) {
  DIR* d = ::opendir(dir.c_str());
  if (!d) return Status::error(dir + ": cannot open the recording directory: " + errno_text());
  std::vector<std::pair<uint64_t, std::string>> found;
  while (dirent* e = ::readdir(d)) {
    uint64_t n = 0;
    if (record_name(e->d_name, n)) found.emplace_back(n, dir + "/" + e->d_name);
  }
  ::closedir(d);
  std::sort(found.begin(), found.end());
  std::vector<std::string> out;
  for (auto& f : found) out.push_back(std::move(f.second));
  return out;
}

Status read_weights_identity(const std::string& path, Manifest& m) {
  uint64_t size = 0;
  std::string why;
  const int fd = open_regular_file(path, size, why);
  if (fd < 0) return Status::error(path + ": the weight file " + why);
  uint8_t h[format::kHeaderBytes];
  const bool got = size >= sizeof(h) && read_exact(fd, h, sizeof(h), why);
  ::close(fd);
  if (!got) return Status::error(path + ": shorter than a .lwm header");
  if (std::memcmp(h, format::kMagic.data(), format::kMagic.size()) != 0)
    return Status::error(path + ": not a .lwm weight file (magic)");
  std::memcpy(&m.weights_bytes, h + format::hdr::file_bytes, 8);
  std::memcpy(&m.weights_body_crc32c, h + format::hdr::body_crc, 4);
  std::memcpy(&m.weights_header_crc32c, h + format::hdr::header_crc, 4);
  return Status::ok();
}

namespace {
std::string hex32(uint32_t v) {
  char b[16];
  std::snprintf(b, sizeof(b), "%08x", v);
  return b;
}

// Reads a field of the manifest, refusing another type (1.9 or 4294967297 for a small integer, "1" for a number).
template <class T>
T field(const nlohmann::json& j, const char* key, const T& fallback, bool required = false) {
  const auto it = j.find(key);
  if (it == j.end()) {
    if (required) throw std::runtime_error(std::string(key) + ": missing");
    return fallback;
  }
  const bool ok = std::is_same_v<T, bool>          ? it->is_boolean()
                  : std::is_same_v<T, std::string> ? it->is_string()
                  : std::is_integral_v<T>          ? it->is_number_integer()
                                                   : it->is_number();
  if (!ok) throw std::runtime_error(std::string(key) + ": wrong type, got " + json_excerpt(*it));
  if constexpr (std::is_integral_v<T> && !std::is_same_v<T, bool>) {
    if (it->is_number_unsigned() ? it->get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<T>::max())
                                 : it->get<int64_t>() < static_cast<int64_t>(std::numeric_limits<T>::min()))
      throw std::runtime_error(std::string(key) + ": out of range, got " + json_excerpt(*it));
  }
  return it->get<T>();
}
}  // namespace

Status write_manifest(const std::string& dir, const Manifest& m) {
  nlohmann::json j;
  j["format"] = "lewam-recording";
  j["version"] = kRecordVersion;
  j["recording_id"] = m.recording_id;
  j["weights"] = {{"path", m.weights_path},
                  {"bytes", m.weights_bytes},
                  {"body_crc32c", hex32(m.weights_body_crc32c)},
                  {"header_crc32c", hex32(m.weights_header_crc32c)}};
  j["build"] = m.build;
  j["isa"] = m.isa;
  j["backend"] = m.backend;
  j["threads"] = m.threads;
  j["schedule"] = m.schedule;
  j["rtc"] = m.rtc;
  j["task"] = m.task_id;
  j["noise_seed"] = m.noise_seed;
  j["ticks"] = m.ticks_file;
  if (m.records >= 0) {
    j["records"] = m.records;
    j["dropped"] = {{"ring_full", m.dropped_ring_full}, {"too_large", m.dropped_too_large},
                    {"write_failed", m.write_failed}};
  }
  std::string text;
  try {
    text = j.dump(2) + "\n";
  } catch (const nlohmann::json::exception&) {
    return Status::error(dir + "/manifest.json: a path or name is not valid UTF-8 and JSON cannot hold it (weights '" +
                         json_excerpt(nlohmann::json(m.weights_path)) + "', ticks '" +
                         json_excerpt(nlohmann::json(m.ticks_file)) + "'): rename it");
  }
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd < 0) return Status::error(dir + ": cannot open the recording directory: " + errno_text());
  const char* what = "open";
  int err = 0;
  const bool ok = write_file_atomically(dfd, ".manifest.json.tmp", "manifest.json",
                                        reinterpret_cast<const uint8_t*>(text.data()), text.size(), what, err);
  if (ok) ::fsync(dfd);
  ::close(dfd);
  if (!ok) return Status::error(dir + "/.manifest.json.tmp: " + what + ": " + std::strerror(err));
  return Status::ok();
}

Result<Manifest> read_manifest(const std::string& dir) {
  const std::string path = dir + "/manifest.json";
  std::string text, why;
  if (!read_small_regular_file(path, 1 << 20, text, why)) {
    if (why == std::string("cannot open: ") + std::strerror(ENOENT))
      return Status::error(path + ": missing (not a recording made by lewam-run --record?)");
    return Status::error(path + ": " + why);
  }
  nlohmann::json j;
  if (std::string err; !parse_json_strict(text, j, err)) return Status::error(path + ": not valid JSON: " + err);
  Manifest m;
  try {
    if (!j.is_object()) throw std::runtime_error("expected a JSON object");
    if (field<std::string>(j, "format", "") != "lewam-recording") return Status::error(path + ": format is not lewam-recording");
    const auto& v = j.at("version");
    if (!v.is_number_unsigned() || v.get<uint64_t>() < kRecordVersionMin || v.get<uint64_t>() > kRecordVersion)
      return Status::error(path + ": version " + json_excerpt(v) + " (this build reads " +
                           std::to_string(kRecordVersionMin) + ".." + std::to_string(kRecordVersion) + ")");
    m.recording_id = field<std::string>(j, "recording_id", "", true);
    if (m.recording_id.size() != 2 * kRecordingIdBytes ||
        m.recording_id.find_first_not_of("0123456789abcdef") != std::string::npos)
      throw std::runtime_error("recording_id: not 32 lowercase hex digits");
    const auto& w = j.at("weights");
    if (!w.is_object()) throw std::runtime_error("weights: expected an object");
    m.weights_path = field<std::string>(w, "path", "", true);
    m.weights_bytes = field<uint64_t>(w, "bytes", 0, true);
    auto crc = [&](const char* key, uint32_t& out) {
      const std::string s = field<std::string>(w, key, "", true);
      char* end = nullptr;
      const unsigned long x = std::strtoul(s.c_str(), &end, 16);
      if (s.size() != 8 || end != s.c_str() + 8) throw std::runtime_error(std::string("weights.") + key + ": not 8 hex digits");
      out = static_cast<uint32_t>(x);
    };
    crc("body_crc32c", m.weights_body_crc32c);
    crc("header_crc32c", m.weights_header_crc32c);
    m.build = field<std::string>(j, "build", "");
    m.isa = field<std::string>(j, "isa", "");
    m.backend = field<std::string>(j, "backend", "cpu");
    m.threads = field<int>(j, "threads", 0);
    m.schedule = field<std::string>(j, "schedule", "");
    m.rtc = field<bool>(j, "rtc", false);
    m.task_id = field<int>(j, "task", 0);
    m.noise_seed = field<uint64_t>(j, "noise_seed", 0);
    m.ticks_file = field<std::string>(j, "ticks", "");
    m.records = field<int64_t>(j, "records", -1);
    if (j.contains("records") && m.records < 0) throw std::runtime_error("records: negative");
    if (const auto d = j.find("dropped"); d != j.end()) {
      if (!d->is_object()) throw std::runtime_error("dropped: expected an object");
      m.dropped_ring_full = field<uint64_t>(*d, "ring_full", 0);
      m.dropped_too_large = field<uint64_t>(*d, "too_large", 0);
      m.write_failed = field<uint64_t>(*d, "write_failed", 0);
    }
  } catch (const std::exception& e) {
    return Status::error(path + ": " + e.what());
  }
  return m;
}

void set_record_counts(const Recorder& r, Manifest& m) {
  m.records = static_cast<int64_t>(r.accepted());
  m.dropped_ring_full = r.dropped_ring_full();
  m.dropped_too_large = r.dropped_too_large();
  m.write_failed = r.write_failed();
}

Status check_recording(const Manifest& m, const std::vector<RecordData>& records, bool partial, std::string& notes) {
  notes.clear();
  auto name = [](const RecordData& r) {
    char b[32];
    std::snprintf(b, sizeof(b), "req-%06u.lwr", r.request);
    return std::string(b);
  };
  std::vector<uint64_t> missing;
  uint64_t expect = 0;
  for (const RecordData& r : records) {
    if (r.recording_id != m.recording_id)
      return Status::error(name(r) + ": from another recording (id " + r.recording_id + ", the manifest's is " +
                           m.recording_id + ")");
    if (r.sequence < expect)
      return Status::error(name(r) + ": sequence " + std::to_string(r.sequence) +
                           (r.sequence + 1 == expect ? " repeats (a duplicated record)" : " out of order (records swapped or renumbered)"));
    if (m.records >= 0 && r.sequence >= static_cast<uint64_t>(m.records))
      return Status::error(name(r) + ": sequence " + std::to_string(r.sequence) + ", but the manifest counts " +
                           std::to_string(m.records) + " records");
    for (; expect < r.sequence && missing.size() < 1000000; ++expect) missing.push_back(expect);
    expect = r.sequence + 1;
  }
  if (m.records >= 0)
    for (; expect < static_cast<uint64_t>(m.records) && missing.size() < 1000000; ++expect) missing.push_back(expect);
  std::string list;
  for (size_t i = 0; i < missing.size() && i < 8; ++i) list += (i ? ", " : "") + std::to_string(missing[i]);
  if (missing.size() > 8) list += ", ...";
  std::string problem;
  if (!missing.empty())
    problem = std::to_string(missing.size()) + " record(s) missing (sequence " + list + "; " +
              std::to_string(m.write_failed) + " failed to write during the run, the rest were deleted)";
  if (m.records < 0)
    problem += std::string(problem.empty() ? "" : "; ") +
               "the recording did not finish (the manifest has no record count: the run was killed or is still running)";
  if (problem.empty()) return Status::ok();
  if (!partial) return Status::error("incomplete recording: " + problem + " (--partial replays the records present)");
  notes = "partial recording: " + problem;
  return Status::ok();
}

}  // namespace lewam::control
