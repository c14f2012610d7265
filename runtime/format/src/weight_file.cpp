// WeightFile::open: map, then validate in the order header → config → directory → tensors vs config → checksums.
// Every read is preceded by a bounds check against the mapping size, so a hostile file cannot make us fault.
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <unordered_map>
#include <unordered_set>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format {
namespace {

std::string hex32(uint32_t v) {
  char b[16];
  std::snprintf(b, sizeof b, "0x%08x", v);
  return b;
}

std::string shape_str(const uint64_t* s, uint32_t n) {
  std::string r = "[";
  for (uint32_t i = 0; i < n; ++i) { if (i) r += ","; r += std::to_string(s[i]); }
  return r + "]";
}
std::string shape_str(const std::vector<uint64_t>& s) { return shape_str(s.data(), static_cast<uint32_t>(s.size())); }

const char* dtype_name(DType d) { return d == DType::bf16 ? "bf16" : d == DType::i8 ? "i8" : "f32"; }
const char* layout_name(Layout l) { return l == Layout::panel16 ? "panel16" : "row_major"; }

// Stored bytes implied by a directory entry's dtype, layout and logical shape; 0 when the combination is invalid.
uint64_t stored_bytes(DType dt, Layout layout, const uint64_t* shape, uint32_t ndim) {
  const uint64_t eb = dtype_bytes(dt);
  if (layout == Layout::panel16) {
    if (ndim != 2) return 0;
    return packed_bytes(shape[0], shape[1], eb);
  }
  uint64_t n = eb;
  for (uint32_t i = 0; i < ndim; ++i) n *= shape[i];
  return n;
}

}  // namespace

WeightFile::~WeightFile() {
  if (map_ && owned_) {
    if (locked_) munlock(map_, size_);
    munmap(map_, size_);
  }
}

const TensorView* WeightFile::find(std::string_view name) const {
  for (const auto& t : tensors_)
    if (t.name == name) return &t;
  return nullptr;
}

Result<std::unique_ptr<WeightFile>> WeightFile::open(const std::string& path, const OpenOptions& options) {
  using R = Result<std::unique_ptr<WeightFile>>;
  const std::string where = path + ": ";
  auto fail = [&](const std::string& m) { return R::failure(where + m); };

  // O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer forever; the type check follows.
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) return fail(std::string("cannot open: ") + std::strerror(errno));
  struct stat st {};
  if (fstat(fd, &st) != 0) {
    const int e = errno;
    ::close(fd);
    return fail(std::string("cannot stat: ") + std::strerror(e));
  }
  if (!S_ISREG(st.st_mode)) {
    ::close(fd);
    return fail(S_ISDIR(st.st_mode) ? "is a directory, not a weight file"
                                    : "not a regular file (a FIFO, socket or device cannot be a weight file)");
  }
  const uint64_t size = static_cast<uint64_t>(st.st_size);
  if (size < kHeaderBytes) {
    ::close(fd);
    return fail("truncated header: file is " + std::to_string(size) + " bytes, the header alone needs " +
                std::to_string(kHeaderBytes));
  }
  // The runtime owns its weight bytes: the file is read into anonymous memory (page-aligned, so every tensor
  // keeps its 4096 alignment), never mapped. A shared or private file mapping still reads the page cache, so
  // truncating the file under a running policy (cp new.lwm live.lwm) raised SIGBUS on the next touched page, and
  // rewriting it in place changed the weights mid-run. Reading costs one copy at load (docs/format.md).
  void* map = mmap(nullptr, size, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (map == MAP_FAILED) {
    const int e = errno;
    ::close(fd);
    return fail("cannot allocate " + std::to_string(size) + " bytes for the weights: " + std::strerror(e));
  }
  // Huge pages when the kernel offers them (THP "madvise" mode): 2 MB pages fault in 512x less often while the file
  // is copied in, and the GEMMs that stream every weight each step miss the TLB less. Best effort.
  (void)madvise(map, size, MADV_HUGEPAGE);
  (void)posix_fadvise(fd, 0, 0, POSIX_FADV_SEQUENTIAL);
  uint64_t got = 0;
  while (got < size) {
    const size_t chunk = static_cast<size_t>(std::min<uint64_t>(size - got, uint64_t(1) << 30));
    const ssize_t r = ::pread(fd, static_cast<uint8_t*>(map) + got, chunk, static_cast<off_t>(got));
    if (r < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (r <= 0) {
      const int e = errno;
      ::close(fd);
      munmap(map, size);
      return fail(r == 0 ? "file shrank while it was being read (" + std::to_string(got) + " of " +
                               std::to_string(size) + " bytes): it is being rewritten; load it again when done"
                         : std::string("read failed at byte ") + std::to_string(got) + ": " + std::strerror(e));
    }
    got += static_cast<uint64_t>(r);
  }
  ::close(fd);
  mprotect(map, size, PROT_READ);  // weights are read-only from here on: a stray write faults instead of corrupting

  std::unique_ptr<WeightFile> wf(new WeightFile());
  wf->path_ = path;
  wf->map_ = map;
  wf->size_ = size;
  return parse(std::move(wf), options);
}

Result<std::unique_ptr<WeightFile>> WeightFile::view_bytes(const void* data, size_t size, const std::string& name,
                                                           const OpenOptions& options) {
  using R = Result<std::unique_ptr<WeightFile>>;
  if (!data || size < kHeaderBytes)
    return R::failure(name + ": truncated header: " + std::to_string(size) + " bytes, the header alone needs " +
                      std::to_string(kHeaderBytes));
  std::unique_ptr<WeightFile> wf(new WeightFile());
  wf->path_ = name;
  wf->map_ = const_cast<void*>(data);  // never written: the borrowed bytes are only read
  wf->size_ = size;
  wf->owned_ = false;
  OpenOptions o = options;
  o.lock_memory = false;  // the caller owns (and locks, if it wants) its bytes
  return parse(std::move(wf), o);
}

namespace {

// The steps of WeightFile::parse, in the order the reader checks them (docs/format.md §8). Each returns the first
// problem it finds (parse prefixes the file's name).
Status bad(const std::string& message) { return Status::error(message); }

// Magic, byte order, version, header checksum, header and file sizes, alignment.
Status check_header(const uint8_t* h, uint64_t size, uint16_t& major, uint16_t& minor) {
  if (std::memcmp(h + hdr::magic, kMagic.data(), kMagic.size()) != 0) {
    std::string found;
    for (size_t i = 0; i < 8; ++i) {
      const char ch = static_cast<char>(h[i]);
      if (ch >= 32 && ch < 127) {
        found += ch;
      } else {
        found += "\\x";
        found += hex32(h[i]).substr(8);
      }
    }
    return bad("bad magic: expected \"LEWAMLWM\", found \"" + found + "\" (not a .lwm weight file)");
  }
  const uint32_t endian = load_u32(h + hdr::endian);
  if (endian != kEndianMarker)
    return bad("endianness marker = " + hex32(endian) + ", expected " + hex32(kEndianMarker) +
               " (file written with a different byte order or corrupted)");
  major = load_u16(h + hdr::version_major);
  minor = load_u16(h + hdr::version_minor);
  const uint32_t stored_hcrc = load_u32(h + hdr::header_crc);
  const uint32_t hcrc = crc32c(h, hdr::header_crc);
  if (major != kVersionMajor) {
    const std::string v = std::to_string(major) + "." + std::to_string(minor);
    const std::string ours = std::to_string(kVersionMajor) + "." + std::to_string(kVersionMinor);
    // A flipped version byte is corruption, not a newer file: the header checksum tells which.
    if (stored_hcrc != hcrc)
      return bad("corrupted header: the version field reads " + v + " (this reader supports " + ours +
                 " and newer minors of major " + std::to_string(kVersionMajor) +
                 ") and the header checksum does not match (header_crc32c = " + hex32(stored_hcrc) +
                 ", computed " + hex32(hcrc) + ")");
    return bad("unsupported format version " + v + ": this reader supports major version " +
               std::to_string(kVersionMajor) + " (" + ours + " and newer minors); re-export the checkpoint with a "
               "matching lewam-export, or update the runtime");
  }
  if (stored_hcrc != hcrc)
    return bad("header checksum mismatch: header_crc32c = " + hex32(stored_hcrc) + ", computed " + hex32(hcrc) +
               " over bytes [0,124) (header corrupted)");
  const uint32_t header_bytes = load_u32(h + hdr::header_bytes);
  if (header_bytes != kHeaderBytes)
    return bad("header_bytes = " + std::to_string(header_bytes) + ", expected " + std::to_string(kHeaderBytes));
  const uint64_t file_bytes = load_u64(h + hdr::file_bytes);
  if (file_bytes != size)
    return bad(std::string(size < file_bytes ? "truncated file: " : "trailing bytes: ") + "header file_bytes = " +
               std::to_string(file_bytes) + ", actual size " + std::to_string(size));
  const uint32_t alignment = load_u32(h + hdr::alignment);
  if (alignment != kAlignment)
    return bad("alignment = " + std::to_string(alignment) + ", expected " + std::to_string(kAlignment));

  return Status::ok();
}

// The config block (and the task names after it): its bounds, checksum and values; the data area's start.
Status read_config(const uint8_t* base, uint64_t size, uint16_t major, uint16_t minor, ModelConfig& config,
                   std::vector<std::string>& task_names, uint64_t& data_offset) {
  const uint8_t* h = base;
  const uint32_t config_bytes = load_u32(h + hdr::config_bytes);
  const uint64_t config_offset = load_u64(h + hdr::config_offset);
  if (config_offset != kHeaderBytes)
    return bad("config_offset = " + std::to_string(config_offset) + ", expected " + std::to_string(kHeaderBytes));
  // Up to 1.2 a minor defines exactly kConfigBytesV1, 1.3 that plus its task-name section; a newer minor may append
  // more.
  const uint32_t names_bytes = minor >= kTaskNamesMinor ? load_u32(h + hdr::task_names_bytes) : 0;
  const uint64_t defined = uint64_t(kConfigBytesV1) + names_bytes;
  const bool exact = minor <= kVersionMinor;
  if (exact ? config_bytes != defined : config_bytes < defined)
    return bad("config_bytes = " + std::to_string(config_bytes) + ", expected " + (exact ? "" : "at least ") +
               std::to_string(defined) + " for version " + std::to_string(major) + "." +
               std::to_string(minor) + (names_bytes ? " with a task-name section of " +
               std::to_string(names_bytes) + " bytes" : ""));
  if (config_offset + config_bytes > size)
    return bad("config block [" + std::to_string(config_offset) + "," + std::to_string(config_offset + config_bytes) +
               ") runs past the end of the file (" + std::to_string(size) + " bytes)");
  const uint32_t stored_ccrc = load_u32(h + hdr::config_crc);
  const uint32_t ccrc = crc32c(base + config_offset, config_bytes);
  if (stored_ccrc != ccrc)
    return bad("config block checksum mismatch: config_crc32c = " + hex32(stored_ccrc) + ", computed " + hex32(ccrc));
  config = decode_config(base + config_offset, config_bytes);
  if (Status s = validate_config(config); !s) return bad(s.message());
  if (names_bytes)
    if (Status s = decode_task_names(base + config_offset + kConfigBytesV1, names_bytes,
                                     config.predictor.num_tasks, task_names); !s)
      return bad(s.message());
  if (minor < version_minor_for(config.weight_dtype))
    return bad("weight_dtype int8 needs format version " + std::to_string(kVersionMajor) + "." +
               std::to_string(version_minor_for(config.weight_dtype)) + ", the header says " +
               std::to_string(major) + "." + std::to_string(minor));
  data_offset = load_u64(h + hdr::data_offset);
  const uint64_t min_data = (config_offset + config_bytes + kAlignment - 1) / kAlignment * kAlignment;
  if (data_offset != min_data)
    return bad("data_offset = " + std::to_string(data_offset) + ", expected " + std::to_string(min_data) +
               " (config end rounded up to 4096)");

  return Status::ok();
}

// Directory entry i: its name (unique), dtype, layout, shape, and data range inside [data_offset, dir_offset).
Status read_entry(const uint8_t* base, uint64_t size, uint64_t data_offset, uint64_t dir_offset, uint32_t i,
                  std::unordered_map<std::string, size_t>& index, TensorView& t) {
  const uint8_t* e = base + dir_offset + uint64_t(i) * kDirEntryBytes;
  const std::string entry = "directory entry " + std::to_string(i);
  const void* nul = std::memchr(e + ent::name, 0, kMaxNameBytes);
  if (!nul) return bad(entry + ": name is not NUL-terminated within 64 bytes");
  t.name.assign(reinterpret_cast<const char*>(e + ent::name));
  if (t.name.empty()) return bad(entry + ": empty name");
  const std::string tn = entry + " ('" + t.name + "')";
  if (!index.emplace(t.name, i).second) return bad(tn + ": duplicate tensor name");
  const uint32_t dt = load_u32(e + ent::dtype), lay = load_u32(e + ent::layout);
  if (dt > 2) return bad(tn + ": dtype code " + std::to_string(dt) + ", expected 0 (f32), 1 (bf16) or 2 (i8)");
  if (lay > 1) return bad(tn + ": layout code " + std::to_string(lay) + ", expected 0 (row_major) or 1 (panel16)");
  t.dtype = static_cast<DType>(dt);
  t.layout = static_cast<Layout>(lay);
  t.ndim = load_u32(e + ent::ndim);
  if (t.ndim < 1 || t.ndim > kMaxDims) return bad(tn + ": ndim = " + std::to_string(t.ndim) + ", expected 1..4");
  for (uint32_t d = 0; d < kMaxDims; ++d) {
    t.shape[d] = load_u64(e + ent::shape + 8 * d);
    if (d < t.ndim && (t.shape[d] == 0 || t.shape[d] > (uint64_t(1) << 32)))
      return bad(tn + ": shape[" + std::to_string(d) + "] = " + std::to_string(t.shape[d]) + " is out of range");
    if (d >= t.ndim && t.shape[d] != 1)
      return bad(tn + ": unused shape[" + std::to_string(d) + "] = " + std::to_string(t.shape[d]) + ", expected 1");
  }
  t.crc32c = load_u32(e + ent::crc);
  t.offset = load_u64(e + ent::offset);
  t.nbytes = load_u64(e + ent::nbytes);
  if (t.offset % kAlignment != 0)
    return bad(tn + ": offset " + std::to_string(t.offset) + " is not a multiple of 4096");
  if (t.offset < data_offset || t.offset > dir_offset || t.nbytes > dir_offset - t.offset)
    return bad(tn + ": data [" + std::to_string(t.offset) + ", +" + std::to_string(t.nbytes) +
               ") lies outside the tensor data area [" + std::to_string(data_offset) + "," +
               std::to_string(dir_offset) + ") of a " + std::to_string(size) + "-byte file");
  // Shapes are bounded by 2^32 per dim and the product is checked against the file size, so no overflow below.
  uint64_t elems = 1;
  for (uint32_t d = 0; d < t.ndim; ++d) {
    if (t.shape[d] > size / elems) return bad(tn + ": shape " + shape_str(t.shape, t.ndim) + " exceeds the file size");
    elems *= t.shape[d];
  }
  const uint64_t want = stored_bytes(t.dtype, t.layout, t.shape, t.ndim);
  if (want == 0) return bad(tn + ": layout panel16 needs a 2-D shape, found " + shape_str(t.shape, t.ndim));
  if (t.nbytes != want)
    return bad(tn + ": nbytes = " + std::to_string(t.nbytes) + ", expected " + std::to_string(want) + " for " +
               dtype_name(t.dtype) + " " + layout_name(t.layout) + " " + shape_str(t.shape, t.ndim));
  t.data = base + t.offset;
  return Status::ok();
}

// The directory's bounds and checksum, then every entry.
Status read_directory(const uint8_t* base, uint64_t size, uint64_t data_offset, std::vector<TensorView>& tensors,
                      std::unordered_map<std::string, size_t>& index) {
  const uint8_t* h = base;
  const uint32_t count = load_u32(h + hdr::tensor_count);
  const uint64_t dir_offset = load_u64(h + hdr::directory_offset);
  const uint64_t dir_bytes = load_u64(h + hdr::directory_bytes);
  if (count == 0 || count > kMaxTensors)
    return bad("tensor_count = " + std::to_string(count) + ", expected 1.." + std::to_string(kMaxTensors));
  if (dir_bytes != uint64_t(count) * kDirEntryBytes)
    return bad("directory_bytes = " + std::to_string(dir_bytes) + ", expected tensor_count * 128 = " +
               std::to_string(uint64_t(count) * kDirEntryBytes));
  if (dir_offset % 8 != 0 || dir_offset < data_offset || dir_offset > size || dir_bytes > size - dir_offset)
    return bad("directory [" + std::to_string(dir_offset) + ", +" + std::to_string(dir_bytes) +
               ") is misaligned or outside the data area [" + std::to_string(data_offset) + "," +
               std::to_string(size) + ")");
  const uint32_t stored_dcrc = load_u32(h + hdr::directory_crc);
  const uint32_t dcrc = crc32c(base + dir_offset, dir_bytes);
  if (stored_dcrc != dcrc)
    return bad("directory checksum mismatch: directory_crc32c = " + hex32(stored_dcrc) + ", computed " + hex32(dcrc));

  tensors.reserve(count);
  for (uint32_t i = 0; i < count; ++i) {
    TensorView t;
    if (Status st = read_entry(base, size, data_offset, dir_offset, i, index, t); !st) return st;
    tensors.push_back(std::move(t));
  }
  return Status::ok();
}

// Sorted by offset, each tensor must end before the next begins.
Status check_overlaps(const std::vector<TensorView>& tensors) {
  std::vector<const TensorView*> by_off;
  for (const auto& t : tensors) by_off.push_back(&t);
  std::sort(by_off.begin(), by_off.end(), [](auto* a, auto* b) { return a->offset < b->offset; });
  for (size_t i = 1; i < by_off.size(); ++i)
    if (by_off[i]->offset < by_off[i - 1]->offset + by_off[i - 1]->nbytes)
      return bad("tensors '" + by_off[i - 1]->name + "' [" + std::to_string(by_off[i - 1]->offset) + ", +" +
                 std::to_string(by_off[i - 1]->nbytes) + ") and '" + by_off[i]->name + "' [" +
                 std::to_string(by_off[i]->offset) + ", +" + std::to_string(by_off[i]->nbytes) + ") overlap");
  return Status::ok();
}

// Every tensor the config's table names (the world-model group all or none), with its shape, dtype and layout;
// nothing else. All mismatches in one message.
Status check_against_config(const ModelConfig& config, const std::vector<TensorView>& tensors,
                            const std::unordered_map<std::string, size_t>& index, uint16_t major, uint16_t minor) {
  const std::vector<TensorSpec> specs = expected_tensors(config);
  std::vector<std::string> errs;
  std::unordered_set<std::string> expected_names;
  // The optional world-model group is all or none: a file with some of it is broken, one with none has no head.
  size_t optional_present = 0, optional_total = 0;
  for (const auto& s : specs)
    if (s.optional) {
      ++optional_total;
      optional_present += index.count(s.name);
    }
  const bool world_model = optional_present > 0;
  for (const auto& s : specs) {
    expected_names.insert(s.name);
    auto it = index.find(s.name);
    if (it == index.end()) {
      if (s.optional && !world_model) continue;
      errs.push_back("missing tensor '" + s.name + "' " + shape_str(s.shape) +
                     (s.optional ? " (the world-model tensors future.* come all together: " +
                                       std::to_string(optional_present) + " of " + std::to_string(optional_total) +
                                       " present)"
                                 : std::string()));
      continue;
    }
    const TensorView& t = tensors[it->second];
    const bool same_shape = t.ndim == s.shape.size() && std::equal(s.shape.begin(), s.shape.end(), t.shape);
    if (!same_shape)
      errs.push_back("tensor '" + s.name + "' has shape " + shape_str(t.shape, t.ndim) + ", the config implies " +
                     shape_str(s.shape));
    if (!s.accepts(t.dtype))
      errs.push_back("tensor '" + s.name + "' has dtype " + dtype_name(t.dtype) + ", expected " + dtype_name(s.dtype));
    if (t.layout != s.layout)
      errs.push_back("tensor '" + s.name + "' has layout " + layout_name(t.layout) + ", expected " +
                     layout_name(s.layout));
  }
  for (const auto& t : tensors)
    if (!expected_names.count(t.name)) errs.push_back("unexpected tensor '" + t.name + "' (not in the config's table)");
  if (world_model && minor < version_minor_for(config.weight_dtype, true))
    errs.push_back("the world-model tensors need format version " + std::to_string(kVersionMajor) + "." +
                   std::to_string(version_minor_for(config.weight_dtype, true)) + ", the header says " +
                   std::to_string(major) + "." + std::to_string(minor));
  if (!errs.empty()) {
    std::string m = "tensor directory does not match the config (" + std::to_string(errs.size()) + " problems): ";
    for (size_t i = 0; i < errs.size() && i < 24; ++i) { if (i) m += "; "; m += errs[i]; }
    if (errs.size() > 24) m += "; ...";
    return bad(m);
  }
  return Status::ok();
}

// One pass over [128, size) in file order; per-tensor CRCs combine into the body CRC.
Status verify_checksums(const uint8_t* base, uint64_t size, const std::vector<TensorView>& tensors) {
  const uint8_t* h = base;
  std::vector<const TensorView*> by_off;
  for (const auto& t : tensors) by_off.push_back(&t);
  std::sort(by_off.begin(), by_off.end(), [](auto* a, auto* b) { return a->offset < b->offset; });
  uint32_t body = 0;
  uint64_t pos = kHeaderBytes;
  for (const TensorView* t : by_off) {
    body = crc32c(base + pos, t->offset - pos, body);  // gap: config block / zero padding
    const uint32_t c = crc32c(t->data, t->nbytes);
    if (c != t->crc32c)
      return bad("tensor '" + t->name + "': checksum mismatch (directory crc32c " + hex32(t->crc32c) +
                 ", data " + hex32(c) + "): data corrupted");
    body = crc32c_combine(body, c, t->nbytes);
    pos = t->offset + t->nbytes;
  }
  body = crc32c(base + pos, size - pos, body);
  const uint32_t stored = load_u32(h + hdr::body_crc);
  if (body != stored)
    return bad("whole-file checksum mismatch: body_crc32c = " + hex32(stored) + ", computed " + hex32(body) +
               " (corruption in padding or metadata outside the tensors)");
  return Status::ok();
}

// The normalisation stats: a = x·std + mean; a zero std zeroes an action, a negative one flips its sign.
Status check_action_stats(const WeightFile& wf) {
  for (const char* name : {"action.mean", "action.std"}) {
    const TensorView* t = wf.find(name);
    if (!t || t->dtype != DType::f32) continue;  // the table check above already named a missing/mistyped tensor
    const bool is_std = name[7] == 's';
    for (uint64_t i = 0; i < t->elements(); ++i) {
      float v;
      std::memcpy(&v, static_cast<const uint8_t*>(t->data) + 4 * i, 4);
      if (!std::isfinite(v) || (is_std && !(v > 0.0f))) {
        char val[32];
        std::snprintf(val, sizeof val, "%g", static_cast<double>(v));
        return bad(std::string("tensor '") + name + "'[" + std::to_string(i) + "] = " + val +
                   (is_std ? ": an action std must be finite and > 0 (the exporter clips it at 1e-6; 0 would "
                              "zero the action, a negative value flip its sign)"
                            : ": an action mean must be finite"));
      }
    }
  }

  return Status::ok();
}

}  // namespace

Result<std::unique_ptr<WeightFile>> WeightFile::parse(std::unique_ptr<WeightFile> wf, const OpenOptions& options) {
  using R = Result<std::unique_ptr<WeightFile>>;
  const std::string where = wf->path_ + ": ";
  auto fail = [&](const Status& s) { return R::failure(where + s.message()); };
  const uint64_t size = wf->size_;
  const uint8_t* base = static_cast<const uint8_t*>(wf->map_);
  if (Status s = check_header(base, size, wf->major_, wf->minor_); !s) return fail(s);
  uint64_t data_offset = 0;
  if (Status s = read_config(base, size, wf->major_, wf->minor_, wf->config_, wf->task_names_, data_offset); !s)
    return fail(s);
  std::unordered_map<std::string, size_t> index;
  if (Status s = read_directory(base, size, data_offset, wf->tensors_, index); !s) return fail(s);
  if (Status s = check_overlaps(wf->tensors_); !s) return fail(s);
  if (Status s = check_against_config(wf->config_, wf->tensors_, index, wf->major_, wf->minor_); !s) return fail(s);
  if (options.verify_checksums)
    if (Status s = verify_checksums(base, size, wf->tensors_); !s) return fail(s);
  if (Status s = check_action_stats(*wf); !s) return fail(s);
  if (options.lock_memory) wf->locked_ = mlock(wf->map_, size) == 0;
  return R(std::move(wf));
}

}  // namespace lewam::format
