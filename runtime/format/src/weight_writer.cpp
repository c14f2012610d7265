// Streaming writer: header placeholder + config block at create(), each tensor appended at the next 4096 boundary,
// directory at the end, header (with all checksums) written last. Writes go to an exclusive temporary in the
// destination's folder (mkstemp: O_CREAT|O_EXCL, so it never follows or reuses an existing path, and its name cannot
// be predicted) that finish() renames into place, so a failed export never leaves a file that looks complete and
// never touches anything but its own temporary. A destination that exists and is not a regular file (symlink,
// directory, FIFO, device) is refused. remove_unfinished_outputs() lets a signal handler delete the temporaries.
#include <fcntl.h>
#include <limits.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <unordered_map>
#include <unordered_set>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format {

namespace {
// Temporaries of unfinished writers, for remove_unfinished_outputs() (async-signal-safe: fixed slots, atomics).
constexpr int kTempSlots = 8;
char g_temp_path[kTempSlots][PATH_MAX];
std::atomic<int> g_temp_used[kTempSlots];

int register_temp(const std::string& p) {
  if (p.size() >= PATH_MAX) return -1;
  for (int i = 0; i < kTempSlots; ++i) {
    int expected = 0;
    if (g_temp_used[i].compare_exchange_strong(expected, 2)) {  // 2 = being filled
      std::memcpy(g_temp_path[i], p.c_str(), p.size() + 1);
      g_temp_used[i].store(1);
      return i;
    }
  }
  return -1;  // more than kTempSlots writers at once: still cleaned on failure, just not from a signal handler
}
void unregister_temp(int slot) {
  if (slot >= 0) g_temp_used[slot].store(0);
}

// "" when path may be (re)placed: absent, or a regular file. Else why not.
std::string destination_problem(const std::string& path) {
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) return errno == ENOENT ? "" : std::string("cannot stat: ") + std::strerror(errno);
  if (S_ISREG(st.st_mode)) return "";
  const char* what = S_ISLNK(st.st_mode)    ? "a symbolic link"
                     : S_ISDIR(st.st_mode)  ? "a directory"
                     : S_ISFIFO(st.st_mode) ? "a FIFO"
                     : S_ISSOCK(st.st_mode) ? "a socket"
                                            : "a device node";
  return std::string("exists and is ") + what +
         ", not a regular file: refusing to replace it (remove it, or write the model somewhere else)";
}
}  // namespace

void remove_unfinished_outputs() noexcept {
  for (int i = 0; i < kTempSlots; ++i)
    if (g_temp_used[i].load() == 1) ::unlink(g_temp_path[i]);
}

struct WeightFileWriter::Impl {
  std::string path, tmp_path;
  ModelConfig cfg;
  int fd = -1;
  uint64_t pos = 0;        // bytes written so far
  uint32_t body_crc = 0;   // CRC32C of bytes [128, pos)
  uint32_t config_crc = 0;
  uint32_t config_bytes = 0;  // kConfigBytesV1, plus the task-name section in a 1.3 file
  uint32_t task_names_bytes = 0;
  uint64_t data_offset = 0;
  std::vector<uint8_t> directory;
  std::unordered_map<std::string, TensorSpec> expected;
  std::unordered_set<std::string> written;
  bool failed = false, finished = false;
  int temp_slot = -1;

  Status write_raw(const void* data, uint64_t n) {
    const uint8_t* p = static_cast<const uint8_t*>(data);
    uint64_t left = n;
    while (left > 0) {
      const size_t chunk = static_cast<size_t>(std::min<uint64_t>(left, uint64_t(1) << 30));
      const ssize_t w = ::write(fd, p, chunk);
      if (w < 0) {
        if (errno == EINTR) continue;
        failed = true;
        return Status::error(tmp_path + ": write failed at byte " + std::to_string(pos) + ": " + std::strerror(errno));
      }
      p += w;
      left -= static_cast<uint64_t>(w);
      pos += static_cast<uint64_t>(w);
    }
    return Status::ok();
  }
  Status write_body(const void* data, uint64_t n) {
    body_crc = crc32c(data, n, body_crc);
    return write_raw(data, n);
  }
  Status pad_to(uint64_t boundary) {
    static const uint8_t zeros[4096] = {};
    while (pos % boundary != 0) {
      const uint64_t n = std::min<uint64_t>(boundary - pos % boundary, sizeof zeros);
      if (Status s = write_body(zeros, n); !s) return s;
    }
    return Status::ok();
  }
};

WeightFileWriter::~WeightFileWriter() {
  if (!impl_) return;
  if (impl_->fd >= 0) ::close(impl_->fd);
  if (!impl_->finished && !impl_->tmp_path.empty()) ::unlink(impl_->tmp_path.c_str());
  unregister_temp(impl_->temp_slot);
}

Result<std::unique_ptr<WeightFileWriter>> WeightFileWriter::create(const std::string& path, const ModelConfig& cfg,
                                                                   const std::vector<std::string>& task_names) {
  using R = Result<std::unique_ptr<WeightFileWriter>>;
  if (Status s = validate_config(cfg); !s) return R::failure(path + ": " + s.message());
  if (!task_names.empty())
    if (Status s = check_task_names(task_names, cfg.predictor.num_tasks); !s) return R::failure(path + ": " + s.message());
  std::unique_ptr<WeightFileWriter> w(new WeightFileWriter());
  w->impl_ = std::make_unique<Impl>();
  Impl& m = *w->impl_;
  m.path = path;
  m.cfg = cfg;
  if (path.empty() || path.back() == '/') return R::failure("'" + path + "': expected a file name for the model");
  if (std::string why = destination_problem(path); !why.empty()) return R::failure(path + ": " + why);
  for (auto& s : expected_tensors(cfg)) m.expected.emplace(s.name, s);
  // Same folder as the destination (rename() is atomic only within one file system), hidden, random suffix.
  const size_t slash = path.rfind('/');
  const std::string dir = slash == std::string::npos ? "" : path.substr(0, slash + 1);
  std::string tmpl = dir + "." + path.substr(slash == std::string::npos ? 0 : slash + 1) + ".tmp-XXXXXX";
  m.fd = ::mkostemp(tmpl.data(), O_CLOEXEC);
  if (m.fd < 0) return R::failure(path + ": cannot create a temporary file in " + (dir.empty() ? "." : dir) + ": " +
                                  std::strerror(errno));
  m.tmp_path = tmpl;
  m.temp_slot = register_temp(m.tmp_path);
  const mode_t um = ::umask(0);  // mkstemp creates 0600; give the model the usual 0644 & ~umask
  ::umask(um);
  (void)::fchmod(m.fd, 0644 & ~um);
  uint8_t header[kHeaderBytes] = {};
  if (Status s = m.write_raw(header, sizeof header); !s) return R(s);
  std::vector<uint8_t> block = encode_config(cfg);
  if (!task_names.empty()) {
    const std::vector<uint8_t> names = encode_task_names(task_names);
    block.insert(block.end(), names.begin(), names.end());
  }
  m.config_bytes = static_cast<uint32_t>(block.size());
  m.task_names_bytes = m.config_bytes - kConfigBytesV1;
  m.config_crc = crc32c(block.data(), block.size());
  if (Status s = m.write_body(block.data(), block.size()); !s) return R(s);
  if (Status s = m.pad_to(kAlignment); !s) return R(s);
  m.data_offset = m.pos;
  return R(std::move(w));
}

Status WeightFileWriter::add(const std::string& name, DType dtype, Layout layout,
                             const std::vector<uint64_t>& shape, const void* data, uint64_t nbytes) {
  Impl& m = *impl_;
  const std::string where = m.path + ": tensor '" + name + "': ";
  if (m.failed || m.finished) return Status::error(where + "writer is no longer usable");
  auto it = m.expected.find(name);
  if (it == m.expected.end()) return Status::error(where + "not part of this config's tensor table");
  if (m.written.count(name)) return Status::error(where + "written twice");
  const TensorSpec& spec = it->second;
  if (!spec.accepts(dtype) || layout != spec.layout || shape != spec.shape) {
    auto shp = [](const std::vector<uint64_t>& s) {
      std::string r = "[";
      for (size_t i = 0; i < s.size(); ++i) { if (i) r += ","; r += std::to_string(s[i]); }
      return r + "]";
    };
    return Status::error(where + "got dtype " + std::to_string(static_cast<int>(dtype)) + " layout " +
                         std::to_string(static_cast<int>(layout)) + " shape " + shp(shape) + ", expected dtype " +
                         std::to_string(static_cast<int>(spec.dtype)) + " layout " +
                         std::to_string(static_cast<int>(spec.layout)) + " shape " + shp(spec.shape));
  }
  uint64_t want;
  if (layout == Layout::panel16) {
    want = packed_bytes(shape[0], shape[1], dtype_bytes(dtype));
  } else {
    want = dtype_bytes(dtype);
    for (uint64_t d : shape) want *= d;
  }
  if (nbytes != want)
    return Status::error(where + "nbytes = " + std::to_string(nbytes) + ", expected " + std::to_string(want));
  if (name.size() + 1 > kMaxNameBytes) return Status::error(where + "name longer than 63 bytes");
  if (shape.empty() || shape.size() > kMaxDims) return Status::error(where + "rank must be 1..4");

  m.written.insert(name);
  if (Status s = m.pad_to(kAlignment); !s) return s;
  const uint64_t offset = m.pos;
  const uint32_t crc = crc32c(data, nbytes);
  m.body_crc = crc32c_combine(m.body_crc, crc, nbytes);
  if (Status s = m.write_raw(data, nbytes); !s) return s;

  uint8_t e[kDirEntryBytes] = {};
  std::memcpy(e + ent::name, name.data(), name.size());
  store_u32(e + ent::dtype, static_cast<uint32_t>(dtype));
  store_u32(e + ent::layout, static_cast<uint32_t>(layout));
  store_u32(e + ent::ndim, static_cast<uint32_t>(shape.size()));
  store_u32(e + ent::crc, crc);
  for (uint32_t d = 0; d < kMaxDims; ++d) store_u64(e + ent::shape + 8 * d, d < shape.size() ? shape[d] : 1);
  store_u64(e + ent::offset, offset);
  store_u64(e + ent::nbytes, nbytes);
  m.directory.insert(m.directory.end(), e, e + kDirEntryBytes);
  return Status::ok();
}

Status WeightFileWriter::finish() {
  Impl& m = *impl_;
  if (m.failed || m.finished) return Status::error(m.path + ": writer is no longer usable");
  std::string missing;
  size_t n_missing = 0;
  const std::vector<TensorSpec> specs = expected_tensors(m.cfg);
  bool world_model = false;  // any of the optional group written: then all of it must be
  for (const auto& s : specs) world_model = world_model || (s.optional && m.written.count(s.name));
  for (const auto& s : specs)
    if (!m.written.count(s.name) && (!s.optional || world_model)) {
      if (n_missing++ < 16) missing += (missing.empty() ? "" : ", ") + s.name;
    }
  if (n_missing)
    return Status::error(m.path + ": " + std::to_string(n_missing) + " tensors of the config were never written: " +
                         missing + (n_missing > 16 ? ", ..." : ""));
  if (Status s = m.pad_to(8); !s) return s;
  const uint64_t dir_offset = m.pos;
  const uint32_t dir_crc = crc32c(m.directory.data(), m.directory.size());
  if (Status s = m.write_body(m.directory.data(), m.directory.size()); !s) return s;

  uint8_t h[kHeaderBytes] = {};
  std::memcpy(h + hdr::magic, kMagic.data(), kMagic.size());
  store_u16(h + hdr::version_major, kVersionMajor);
  store_u16(h + hdr::version_minor, file_version_minor(m.cfg.weight_dtype, m.task_names_bytes != 0, world_model));
  store_u32(h + hdr::endian, kEndianMarker);
  store_u32(h + hdr::header_bytes, kHeaderBytes);
  store_u32(h + hdr::config_bytes, m.config_bytes);
  store_u32(h + hdr::task_names_bytes, m.task_names_bytes);
  store_u64(h + hdr::config_offset, kHeaderBytes);
  store_u64(h + hdr::directory_offset, dir_offset);
  store_u64(h + hdr::directory_bytes, m.directory.size());
  store_u32(h + hdr::tensor_count, static_cast<uint32_t>(m.directory.size() / kDirEntryBytes));
  store_u32(h + hdr::alignment, kAlignment);
  store_u64(h + hdr::data_offset, m.data_offset);
  store_u64(h + hdr::file_bytes, m.pos);
  store_u32(h + hdr::config_crc, m.config_crc);
  store_u32(h + hdr::directory_crc, dir_crc);
  store_u32(h + hdr::body_crc, m.body_crc);
  reseal_header(h);
  if (::pwrite(m.fd, h, sizeof h, 0) != static_cast<ssize_t>(sizeof h)) {
    m.failed = true;
    return Status::error(m.tmp_path + ": writing the header failed: " + std::strerror(errno));
  }
  if (::close(m.fd) != 0) {
    m.fd = -1;
    m.failed = true;  // the destructor deletes the temporary
    return Status::error(m.tmp_path + ": close failed: " + std::strerror(errno));
  }
  m.fd = -1;
  if (std::string why = destination_problem(m.path); !why.empty()) {  // appeared while we wrote
    m.failed = true;
    return Status::error(m.path + ": " + why);
  }
  if (::rename(m.tmp_path.c_str(), m.path.c_str()) != 0) {
    m.failed = true;
    return Status::error(m.path + ": rename from " + m.tmp_path + " failed: " + std::strerror(errno));
  }
  m.finished = true;
  unregister_temp(m.temp_slot);
  m.temp_slot = -1;
  return Status::ok();
}

}  // namespace lewam::format
