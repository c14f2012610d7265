#include "lewam/control/recorder.h"

#include <dirent.h>
#include <fcntl.h>
#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

#ifndef LEWAM_BUILD_VERSION
#define LEWAM_BUILD_VERSION "unknown"
#endif

static_assert(std::endian::native == std::endian::little, "the record format is little-endian");

namespace lewam::control {
namespace {

constexpr char kMagic[8] = {'L', 'E', 'W', 'A', 'M', 'R', 'E', 'C'};
constexpr size_t kMetaBytes = 4 * 16 + 4 + 8 * 8 + 8 * kRecordStateDim;  // fixed payload fields (see the header)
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
    if (name[i] < '0' || name[i] > '9') return false;
    v = v * 10 + static_cast<uint64_t>(name[i] - '0');
  }
  number = v;
  return true;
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
  std::unique_ptr<Recorder> r(new Recorder());
  r->opt_ = o;
  r->dir_fd_ = fd;
  const size_t ha = static_cast<size_t>(o.horizon) * static_cast<size_t>(o.action_dim) * sizeof(float);
  r->slot_capacity_ = kRecordHeaderBytes + kMetaBytes + 3 * ha + 3 * frames_bytes(o.max_width, o.max_height);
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

bool Recorder::try_record(const RecordInput& in) noexcept {
  const int H = opt_.horizon, A = opt_.action_dim;
  const bool guided = in.guidance && in.guidance->target_rows > 0 && in.guidance->target;
  const int rows = guided ? std::clamp(in.guidance->target_rows, 0, H) : 0;
  size_t frame_total = 0;
  bool fits = in.views && in.noise && in.actions;
  for (int i = 0; fits && i < 3; ++i) {
    const ImageView& v = in.views[i];
    fits = v.data && v.width > 0 && v.height > 0 && v.width <= opt_.max_width && v.height <= opt_.max_height &&
           v.stride_bytes >= 3 * v.width;
    if (fits) frame_total += frames_bytes(v.width, v.height);
  }
  const size_t ha = static_cast<size_t>(H) * static_cast<size_t>(A);
  const size_t payload = kMetaBytes + (2 * ha + static_cast<size_t>(rows) * static_cast<size_t>(A)) * sizeof(float) +
                         frame_total;
  if (!fits || kRecordHeaderBytes + payload > slot_capacity_) {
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
  w.v<uint64_t>(payload);
  std::memset(w.p, 0, kRecordHeaderBytes - 24);
  w.p = s.bytes.get() + kRecordHeaderBytes;
  w.v<uint32_t>(in.request);
  w.v<int32_t>(in.task_id);
  w.v<int32_t>(static_cast<int32_t>(in.status));
  w.v<int32_t>(H);
  w.v<int32_t>(A);
  for (int i = 0; i < 3; ++i) w.v<int32_t>(in.views[i].width);
  for (int i = 0; i < 3; ++i) w.v<int32_t>(in.views[i].height);
  w.v<int32_t>(in.state ? 1 : 0);
  w.v<int32_t>(guided ? 1 : 0);
  w.v<int32_t>(rows);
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
  w.bytes(in.noise, ha * sizeof(float));
  if (rows > 0) w.bytes(in.guidance->target, static_cast<size_t>(rows) * static_cast<size_t>(A) * sizeof(float));
  w.bytes(in.actions, ha * sizeof(float));
  for (int i = 0; i < 3; ++i) {
    const ImageView& v = in.views[i];
    for (int y = 0; y < v.height; ++y) w.bytes(v.data + static_cast<size_t>(y) * static_cast<size_t>(v.stride_bytes),
                                               static_cast<size_t>(v.width) * 3);
  }
  s.size = kRecordHeaderBytes + payload;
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
  const int fd = ::openat(dir_fd_, tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  bool ok = fd >= 0;
  const char* what = "open";
  if (ok && !write_all(fd, b, s.size)) ok = false, what = "write";
  if (ok && ::fsync(fd) != 0) ok = false, what = "fsync";
  const int err = errno;
  if (fd >= 0 && ::close(fd) != 0 && ok) ok = false, what = "close";
  if (ok && ::renameat(dir_fd_, tmp, dir_fd_, name) != 0) ok = false, what = "rename";
  if (!ok) {
    ::unlinkat(dir_fd_, tmp, 0);
    if (last_error_.empty()) {
      try {
        last_error_ = opt_.dir + "/" + tmp + ": " + what + ": " + std::strerror(err ? err : errno);
      } catch (...) {
      }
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

Result<RecordData> read_record(const std::string& path) {
  auto bad = [&](const std::string& why) { return Status::error(path + ": " + why); };
  std::ifstream f(path, std::ios::binary);
  if (!f) return bad("cannot open: " + errno_text());
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  if (bytes.size() < kRecordHeaderBytes)
    return bad("truncated: " + std::to_string(bytes.size()) + " bytes, the header alone is " +
               std::to_string(kRecordHeaderBytes));
  const uint8_t* b = bytes.data();
  if (std::memcmp(b, kMagic, 8) != 0) return bad("not a LeWAM record (magic)");
  uint32_t version, hbytes, pcrc, hcrc;
  uint64_t payload;
  std::memcpy(&version, b + 8, 4);
  std::memcpy(&hbytes, b + 12, 4);
  std::memcpy(&payload, b + 16, 8);
  std::memcpy(&pcrc, b + 24, 4);
  std::memcpy(&hcrc, b + 60, 4);
  if (format::crc32c(b, 60) != hcrc) return bad("header CRC32C mismatch (corrupt header)");
  if (version != kRecordVersion)
    return bad("version " + std::to_string(version) + " (this build reads " + std::to_string(kRecordVersion) + ")");
  if (hbytes != kRecordHeaderBytes) return bad("header_bytes " + std::to_string(hbytes));
  if (payload != bytes.size() - kRecordHeaderBytes)
    return bad("truncated: payload_bytes says " + std::to_string(payload) + ", the file holds " +
               std::to_string(bytes.size() - kRecordHeaderBytes));
  if (format::crc32c(b + kRecordHeaderBytes, payload) != pcrc) return bad("payload CRC32C mismatch (corrupt record)");
  RecordData r;
  Get g{b + kRecordHeaderBytes, b + bytes.size()};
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
  if (!g.ok) return bad("payload shorter than its fixed fields");
  if (st < 0 || st > static_cast<int32_t>(InferStatus::backend_failed)) return bad("infer_status " + std::to_string(st));
  r.status = static_cast<InferStatus>(st);
  if (r.horizon < 1 || r.horizon > 4096 || r.action_dim < 1 || r.action_dim > 4096)
    return bad("horizon/action_dim outside 1..4096");
  if (r.guide_rows < 0 || r.guide_rows > r.horizon) return bad("guide_rows " + std::to_string(r.guide_rows));
  for (int i = 0; i < 3; ++i) {
    if (r.width[static_cast<size_t>(i)] < 1 || r.width[static_cast<size_t>(i)] > kMaxDim ||
        r.height[static_cast<size_t>(i)] < 1 || r.height[static_cast<size_t>(i)] > kMaxDim)
      return bad("frame " + std::to_string(i) + " size outside 1.." + std::to_string(kMaxDim));
  }
  const size_t ha = static_cast<size_t>(r.horizon) * static_cast<size_t>(r.action_dim);
  size_t need = (2 * ha + static_cast<size_t>(r.guide_rows) * static_cast<size_t>(r.action_dim)) * sizeof(float);
  for (int i = 0; i < 3; ++i) need += frames_bytes(r.width[static_cast<size_t>(i)], r.height[static_cast<size_t>(i)]);
  if (static_cast<size_t>(g.end - g.p) != need)
    return bad("payload size disagrees with its horizon, action_dim, guide_rows and frame sizes");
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
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status::error(path + ": cannot open the weight file: " + errno_text());
  uint8_t h[format::kHeaderBytes];
  if (!f.read(reinterpret_cast<char*>(h), sizeof(h)))
    return Status::error(path + ": shorter than a .lwm header");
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
}  // namespace

Status write_manifest(const std::string& dir, const Manifest& m) {
  nlohmann::json j;
  j["format"] = "lewam-recording";
  j["version"] = kRecordVersion;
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
  const std::string tmp = dir + "/.manifest.json.tmp", path = dir + "/manifest.json";
  {
    std::ofstream f(tmp, std::ios::trunc);
    if (!f) return Status::error(tmp + ": cannot write: " + errno_text());
    f << j.dump(2) << "\n";
    if (!f.flush()) return Status::error(tmp + ": write failed");
  }
  const int fd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) return Status::error(path + ": rename failed: " + errno_text());
  return Status::ok();
}

Result<Manifest> read_manifest(const std::string& dir) {
  const std::string path = dir + "/manifest.json";
  std::ifstream f(path);
  if (!f) return Status::error(path + ": missing (not a recording made by lewam-run --record?)");
  Manifest m;
  try {
    nlohmann::json j = nlohmann::json::parse(f);
    if (j.value("format", std::string()) != "lewam-recording") return Status::error(path + ": format is not lewam-recording");
    if (j.at("version").get<uint32_t>() != kRecordVersion)
      return Status::error(path + ": version " + j.at("version").dump() + " (this build reads " +
                           std::to_string(kRecordVersion) + ")");
    const auto& w = j.at("weights");
    m.weights_path = w.at("path").get<std::string>();
    m.weights_bytes = w.at("bytes").get<uint64_t>();
    auto crc = [&](const char* key, uint32_t& out) {
      const std::string s = w.at(key).get<std::string>();
      char* end = nullptr;
      const unsigned long v = std::strtoul(s.c_str(), &end, 16);
      if (s.size() != 8 || end != s.c_str() + 8) throw std::runtime_error(std::string("weights.") + key + ": not 8 hex digits");
      out = static_cast<uint32_t>(v);
    };
    crc("body_crc32c", m.weights_body_crc32c);
    crc("header_crc32c", m.weights_header_crc32c);
    m.build = j.value("build", std::string());
    m.isa = j.value("isa", std::string());
    m.backend = j.value("backend", std::string("cpu"));
    m.threads = j.value("threads", 0);
    m.schedule = j.value("schedule", std::string());
    m.rtc = j.value("rtc", false);
    m.task_id = j.value("task", 0);
    m.noise_seed = j.value("noise_seed", uint64_t{0});
    m.ticks_file = j.value("ticks", std::string());
  } catch (const std::exception& e) {
    return Status::error(path + ": " + e.what());
  }
  return m;
}

}  // namespace lewam::control
