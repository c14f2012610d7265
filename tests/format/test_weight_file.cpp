// WeightFile reader/writer: round trip, and every malformed-file case names what is wrong.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "tiny_file.h"

namespace lewam::format {
namespace {

using test::entry_index;
using test::entry_offset;
using test::read_bytes;
using test::reseal_metadata;
using test::temp_path;
using test::tiny_config;
using test::write_bytes;
using test::write_tiny_file;

class WeightFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = temp_path("wf");
    written_ = write_tiny_file(path_, tiny_config());
    bytes_ = read_bytes(path_);
  }
  void TearDown() override {
    std::remove(path_.c_str());
    std::remove(bad_.c_str());
  }
  // Writes `b` to a second file and returns the open() error (fails the test if it opened).
  std::string open_error(const std::vector<uint8_t>& b, OpenOptions o = {}) {
    bad_ = temp_path("bad");
    write_bytes(bad_, b);
    auto r = WeightFile::open(bad_, o);
    EXPECT_FALSE(r.is_ok()) << "malformed file was accepted";
    return r.is_ok() ? std::string() : r.message();
  }
  std::string path_, bad_;
  std::map<std::string, std::vector<uint8_t>> written_;
  std::vector<uint8_t> bytes_;
};

TEST_F(WeightFileTest, RoundTripConfigAndData) {
  auto r = WeightFile::open(path_);
  ASSERT_TRUE(r.is_ok()) << r.message();
  const WeightFile& f = **r;
  EXPECT_EQ(f.version_major(), kVersionMajor);
  EXPECT_EQ(f.version_minor(), 0);  // an f32 file stays 1.0 (version_minor_for): older readers load it
  EXPECT_EQ(encode_config(f.config()), encode_config(tiny_config()));
  EXPECT_EQ(f.config().arena_bytes, 12345u);
  size_t required = 0;
  for (const auto& s : expected_tensors(tiny_config())) required += !s.optional;
  EXPECT_EQ(f.tensors().size(), required);
  for (const auto& [name, data] : written_) {
    const TensorView* t = f.find(name);
    ASSERT_NE(t, nullptr) << name;
    EXPECT_EQ(t->offset % 4096, 0u);
    ASSERT_EQ(t->nbytes, data.size());
    EXPECT_EQ(std::memcmp(t->data, data.data(), data.size()), 0) << name;
  }
  EXPECT_EQ(f.find("no.such.tensor"), nullptr);
  EXPECT_EQ(f.file_bytes(), bytes_.size());
}

TEST_F(WeightFileTest, Bf16FileRoundTrips) {
  const std::string p = temp_path("bf16");
  auto data = write_tiny_file(p, tiny_config(WeightDtype::bf16));
  auto r = WeightFile::open(p);
  ASSERT_TRUE(r.is_ok()) << r.message();
  const TensorView* t = (*r)->find("enc.0.qkv.w");
  ASSERT_NE(t, nullptr);
  EXPECT_EQ(t->dtype, DType::bf16);
  EXPECT_EQ(t->layout, Layout::panel16);
  EXPECT_EQ(t->nbytes, packed_bytes(48, 16, 2));
  EXPECT_EQ((*r)->find("enc.0.qkv.b")->dtype, DType::f32);  // 1-D tensors stay f32
  std::remove(p.c_str());
}

// The optional world-model group: a file with all of it is 1.2 and loads with it; the writer refuses part of it; a
// reader refuses part of it (naming the missing ones) and the group under a 1.1 header.
TEST_F(WeightFileTest, WorldModelGroupIsAllOrNoneAndNeedsVersion12) {
  const std::string p = temp_path("wm");
  write_tiny_file(p, tiny_config(), 3, {}, true);
  {
    auto r = WeightFile::open(p);
    ASSERT_TRUE(r.is_ok()) << r.message();
    EXPECT_EQ((*r)->version_minor(), 2);
    ASSERT_NE((*r)->find("future.head.fc1.w"), nullptr);
    EXPECT_EQ((*r)->find("future.head.fc1.w")->layout, Layout::panel16);
  }
  std::vector<uint8_t> b = read_bytes(p);
  store_u16(b.data() + hdr::version_minor, 1);
  reseal_metadata(b);
  std::string e = open_error(b);
  EXPECT_NE(e.find("the world-model tensors need format version 1.2, the header says 1.1"), std::string::npos) << e;
  // a directory entry renamed from a group member to a name outside the table: one member missing, one unexpected
  b = read_bytes(p);
  const size_t ent = entry_offset(b, entry_index(b, "future.rope.sin"));
  std::memcpy(b.data() + ent, "future.rope.zzz", 15);
  reseal_metadata(b);
  e = open_error(b);
  EXPECT_NE(e.find("missing tensor 'future.rope.sin'"), std::string::npos) << e;
  EXPECT_NE(e.find("come all together"), std::string::npos) << e;
  // the writer: everything but one member of the group
  {
    auto w = WeightFileWriter::create(p + ".part", tiny_config());
    ASSERT_TRUE(w.is_ok()) << w.message();
    for (const auto& spec : expected_tensors(tiny_config())) {
      if (spec.name == "future.mask_token") continue;
      uint64_t bytes = spec.layout == Layout::panel16 ? packed_bytes(spec.shape[0], spec.shape[1], dtype_bytes(spec.dtype))
                                                       : dtype_bytes(spec.dtype);
      if (spec.layout != Layout::panel16)
        for (auto d : spec.shape) bytes *= d;
      std::vector<uint8_t> data(bytes, 0);
      if (spec.name == "action.std") {
        const float one = 1.0f;
        for (size_t i = 0; i + 4 <= data.size(); i += 4) std::memcpy(data.data() + i, &one, 4);
      }
      ASSERT_TRUE((*w)->add(spec.name, spec.dtype, spec.layout, spec.shape, data.data(), bytes).is_ok()) << spec.name;
    }
    const Status st = (*w)->finish();
    ASSERT_FALSE(st.is_ok());
    EXPECT_NE(st.message().find("future.mask_token"), std::string::npos) << st.message();
  }
  std::remove(p.c_str());
  std::remove((p + ".part").c_str());
}

TEST_F(WeightFileTest, TruncatedAtEveryRegion) {
  const size_t cuts[] = {0, 7, 12, 64, 100, 127, 128, 200, 4095, 4096, 4100, bytes_.size() / 2, bytes_.size() - 1};
  for (size_t cut : cuts) {
    std::vector<uint8_t> b(bytes_.begin(), bytes_.begin() + static_cast<long>(cut));
    const std::string e = open_error(b);
    EXPECT_NE(e.find("truncated"), std::string::npos) << "cut " << cut << ": " << e;
  }
}

TEST_F(WeightFileTest, BitFlipInTensorDataNamesTheTensor) {
  const uint32_t i = entry_index(bytes_, "pred.0.fc1.w");
  const uint64_t off = load_u64(bytes_.data() + entry_offset(bytes_, i) + ent::offset);
  auto b = bytes_;
  b[off + 17] ^= 0x10;
  const std::string e = open_error(b);
  EXPECT_NE(e.find("pred.0.fc1.w"), std::string::npos) << e;
  EXPECT_NE(e.find("checksum"), std::string::npos) << e;
  // Without checksum verification the same file opens (the caller asked for speed over integrity).
  OpenOptions fast;
  fast.verify_checksums = false;
  write_bytes(bad_, b);
  EXPECT_TRUE(WeightFile::open(bad_, fast).is_ok());
}

TEST_F(WeightFileTest, BitFlipInPaddingIsAWholeFileChecksumError) {
  auto b = bytes_;
  b[1000] ^= 0x01;  // zero padding between the config block and the first tensor
  const std::string e = open_error(b);
  EXPECT_NE(e.find("whole-file checksum"), std::string::npos) << e;
}

TEST_F(WeightFileTest, BitFlipInHeader) {
  auto b = bytes_;
  b[hdr::directory_offset + 1] ^= 0x04;
  const std::string e = open_error(b);
  EXPECT_NE(e.find("header checksum"), std::string::npos) << e;
}

TEST_F(WeightFileTest, BitFlipInConfigAndDirectory) {
  auto b = bytes_;
  b[kHeaderBytes + 20] ^= 0x02;
  EXPECT_NE(open_error(b).find("config block checksum"), std::string::npos);
  b = bytes_;
  b[entry_offset(b, 3) + 2] ^= 0x02;
  EXPECT_NE(open_error(b).find("directory checksum"), std::string::npos);
}

TEST_F(WeightFileTest, WrongMagic) {
  auto b = bytes_;
  std::memcpy(b.data(), "GGUF\0\0\0\0", 8);
  const std::string e = open_error(b);
  EXPECT_NE(e.find("bad magic"), std::string::npos) << e;
  EXPECT_NE(e.find("GGUF"), std::string::npos) << e;
}

TEST_F(WeightFileTest, WrongEndiannessMarker) {
  auto b = bytes_;
  store_u32(b.data() + hdr::endian, 0x04030201u);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("endianness marker"), std::string::npos);
}

TEST_F(WeightFileTest, NewerMajorVersionIsRefused) {
  auto b = bytes_;
  store_u16(b.data() + hdr::version_major, kVersionMajor + 1);
  reseal_metadata(b);
  const std::string e = open_error(b);
  EXPECT_NE(e.find("unsupported format version 2.0"), std::string::npos) << e;
  EXPECT_NE(e.find("supports major version 1"), std::string::npos) << e;
}

// A flipped bit in the version field without a matching checksum is corruption, and the message says so with both
// version numbers (it once said "re-export", as if the file were merely newer).
TEST_F(WeightFileTest, FlippedVersionByteSaysCorruptedWithBothVersions) {
  for (size_t at : {hdr::version_major, hdr::version_major + 1}) {
    auto b = bytes_;
    b[at] ^= 0x04;
    const std::string e = open_error(b);
    EXPECT_NE(e.find("corrupted header"), std::string::npos) << e;
    const std::string v = std::to_string(load_u16(b.data() + hdr::version_major)) + ".0";
    EXPECT_NE(e.find("reads " + v), std::string::npos) << e;
    EXPECT_NE(e.find("supports 1." + std::to_string(kVersionMinor)), std::string::npos) << e;
    EXPECT_EQ(e.find("re-export"), std::string::npos) << e;
  }
}

TEST_F(WeightFileTest, NewerMinorVersionWithLongerConfigIsAccepted) {
  auto b = bytes_;
  store_u16(b.data() + hdr::version_minor, kVersionMinor + 3);
  // A newer minor appends config fields: the reader must ignore the 8 unknown trailing bytes.
  store_u32(b.data() + kHeaderBytes + kConfigBytesV1, 0xdeadbeef);
  store_u32(b.data() + hdr::config_bytes, kConfigBytesV1 + 8);
  const uint64_t body_start = kHeaderBytes;
  store_u32(b.data() + hdr::body_crc, crc32c(b.data() + body_start, b.size() - body_start));
  reseal_metadata(b);
  write_bytes(path_, b);
  auto r = WeightFile::open(path_);
  ASSERT_TRUE(r.is_ok()) << r.message();
  EXPECT_EQ((*r)->version_minor(), kVersionMinor + 3);
  EXPECT_EQ(encode_config((*r)->config()), encode_config(tiny_config()));
  // The same longer block in a minor-0 file is an error: that version defines the exact size.
  store_u16(b.data() + hdr::version_minor, kVersionMinor);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("config_bytes"), std::string::npos);
}

TEST_F(WeightFileTest, OffsetPastTheEnd) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "task_embed"));
  store_u64(b.data() + e + ent::offset, (b.size() / 4096 + 10) * 4096);
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("task_embed"), std::string::npos) << m;
  EXPECT_NE(m.find("outside the tensor data area"), std::string::npos) << m;
}

TEST_F(WeightFileTest, HugeSizeDoesNotOverflow) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "task_embed"));
  store_u64(b.data() + e + ent::nbytes, ~uint64_t(0) - 100);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("task_embed"), std::string::npos);
}

TEST_F(WeightFileTest, MisalignedOffset) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "enc.ln.w"));
  store_u64(b.data() + e + ent::offset, load_u64(b.data() + e + ent::offset) + 64);
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("enc.ln.w"), std::string::npos) << m;
  EXPECT_NE(m.find("multiple of 4096"), std::string::npos) << m;
}

TEST_F(WeightFileTest, OverlappingTensors) {
  auto b = bytes_;
  const size_t e0 = entry_offset(b, entry_index(b, "enc.ln.w"));
  const size_t e1 = entry_offset(b, entry_index(b, "enc.ln.b"));
  store_u64(b.data() + e1 + ent::offset, load_u64(b.data() + e0 + ent::offset));
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("overlap"), std::string::npos) << m;
  EXPECT_NE(m.find("enc.ln."), std::string::npos) << m;
}

TEST_F(WeightFileTest, ShapeContradictingTheConfig) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "enc.pos"));  // [4, 16] f32
  store_u64(b.data() + e + ent::shape, 2);
  store_u64(b.data() + e + ent::nbytes, 2 * 16 * 4);
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("'enc.pos' has shape [2,16], the config implies [4,16]"), std::string::npos) << m;
}

TEST_F(WeightFileTest, NbytesContradictingTheShape) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "enc.0.fc1.w"));
  store_u64(b.data() + e + ent::nbytes, 32 * 16 * 4 - 4);  // unpacked size minus one float: not the PANEL16 size
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("enc.0.fc1.w"), std::string::npos) << m;
  EXPECT_NE(m.find("nbytes"), std::string::npos) << m;
}

TEST_F(WeightFileTest, ConfigThatDisagreesWithTheTensors) {
  auto b = bytes_;
  ModelConfig c = tiny_config();
  c.encoder.mlp = 48;  // valid config, but the file's fc1/fc2 tensors are 32 wide
  const auto block = encode_config(c);
  std::memcpy(b.data() + kHeaderBytes, block.data(), block.size());
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("'enc.0.fc1.w' has shape [32,16], the config implies [48,16]"), std::string::npos) << m;
  EXPECT_NE(m.find("enc.0.fc2.w"), std::string::npos) << m;
}

TEST_F(WeightFileTest, InvalidConfigInFile) {
  auto b = bytes_;
  ModelConfig c = tiny_config();
  c.predictor.grid_w = 3;
  const auto block = encode_config(c);
  std::memcpy(b.data() + kHeaderBytes, block.data(), block.size());
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("grid_h * grid_w"), std::string::npos);
}

TEST_F(WeightFileTest, MissingTensor) {
  auto b = bytes_;
  const uint32_t n = load_u32(b.data() + hdr::tensor_count);
  store_u32(b.data() + hdr::tensor_count, n - 1);  // drops the last entry, action.std
  store_u64(b.data() + hdr::directory_bytes, uint64_t(n - 1) * kDirEntryBytes);
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("missing tensor 'action.std'"), std::string::npos) << m;
}

TEST_F(WeightFileTest, ExtraAndMissingTensorByRename) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "pred.0.q_norm.w"));
  std::memcpy(b.data() + e, "pred.0.bogus.w", 15);
  reseal_metadata(b);
  const std::string m = open_error(b);
  EXPECT_NE(m.find("unexpected tensor 'pred.0.bogus.w'"), std::string::npos) << m;
  EXPECT_NE(m.find("missing tensor 'pred.0.q_norm.w'"), std::string::npos) << m;
}

TEST_F(WeightFileTest, DuplicateName) {
  auto b = bytes_;
  const size_t e = entry_offset(b, entry_index(b, "enc.ln.b"));
  std::memcpy(b.data() + e, "enc.ln.w", 9);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("duplicate tensor name"), std::string::npos);
}

TEST_F(WeightFileTest, NameWithoutTerminator) {
  auto b = bytes_;
  std::memset(b.data() + entry_offset(b, 0), 'a', kMaxNameBytes);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("not NUL-terminated"), std::string::npos);
}

TEST_F(WeightFileTest, UnknownDtypeAndLayoutCodes) {
  auto b = bytes_;
  store_u32(b.data() + entry_offset(b, 2) + ent::dtype, 7);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("dtype code 7"), std::string::npos);
  b = bytes_;
  store_u32(b.data() + entry_offset(b, 2) + ent::layout, 9);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("layout code 9"), std::string::npos);
}

TEST_F(WeightFileTest, TensorCountAndDirectoryBounds) {
  auto b = bytes_;
  store_u32(b.data() + hdr::tensor_count, 0);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("tensor_count"), std::string::npos);
  b = bytes_;
  store_u64(b.data() + hdr::directory_offset, b.size() - 64);
  reseal_metadata(b);
  EXPECT_NE(open_error(b).find("directory"), std::string::npos);
}

TEST_F(WeightFileTest, TrailingGarbage) {
  auto b = bytes_;
  b.push_back(0);
  EXPECT_NE(open_error(b).find("trailing bytes"), std::string::npos);
}

TEST(WeightFileOpen, MissingFileAndDirectory) {
  auto r = WeightFile::open("/nonexistent/dir/model.lwm");
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("/nonexistent/dir/model.lwm"), std::string::npos);
  auto d = WeightFile::open("/tmp");
  ASSERT_FALSE(d.is_ok());
  EXPECT_NE(d.message().find("is a directory"), std::string::npos) << d.message();
}

// A FIFO (or any non-regular file) is refused at once; a blocking open would wait for a writer forever.
TEST(WeightFileOpen, FifoIsRefusedWithoutBlocking) {
  const std::string fifo = test::temp_path("fifo");
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const auto t0 = std::chrono::steady_clock::now();
  auto r = WeightFile::open(fifo);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::remove(fifo.c_str());
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("not a regular file"), std::string::npos) << r.message();
  EXPECT_LT(s, 1.0);
  auto n = WeightFile::open("/dev/null");
  ASSERT_FALSE(n.is_ok());
  EXPECT_NE(n.message().find("not a regular file"), std::string::npos) << n.message();
}

// The reader owns the bytes: after the file is truncated, rewritten in place or deleted, every tensor still reads
// what was loaded (a file mapping raised SIGBUS on the first page past the new end, or saw the new bytes).
TEST_F(WeightFileTest, TensorsSurviveTheFileBeingTruncatedRewrittenOrDeleted) {
  for (int what = 0; what < 3; ++what) {
    write_bytes(path_, bytes_);
    OpenOptions o;
    o.lock_memory = what == 2;
    auto r = WeightFile::open(path_, o);
    ASSERT_TRUE(r.is_ok()) << r.message();
    if (what == 0) {
      ASSERT_EQ(::truncate(path_.c_str(), 0), 0);
    } else if (what == 1) {
      std::vector<uint8_t> junk(bytes_.size(), 0xa5);
      write_bytes(path_, junk);
    } else {
      ASSERT_EQ(::truncate(path_.c_str(), 4096), 0);
      std::remove(path_.c_str());
    }
    for (const auto& t : (*r)->tensors()) {
      const auto& want = written_.at(t.name);
      ASSERT_EQ(t.nbytes, want.size());
      ASSERT_EQ(std::memcmp(t.data, want.data(), want.size()), 0) << t.name << " case " << what;
      ASSERT_EQ(reinterpret_cast<uintptr_t>(t.data) % 4096, 0u) << t.name;
    }
  }
}

// action.std ≤ 0 or non-finite (0 zeroes an action, −1 flips its sign) and a non-finite action.mean are refused at
// load, with the element named, even when every checksum is intact.
TEST_F(WeightFileTest, BadActionStatsAreRefusedAtLoad) {
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  for (auto [name, value] : {std::pair<const char*, float>{"action.std", 0.0f}, {"action.std", -1.0f},
                             {"action.std", nan}, {"action.std", inf}, {"action.mean", nan}, {"action.mean", -inf}}) {
    auto b = bytes_;
    const size_t e = test::entry_offset(b, test::entry_index(b, name));
    std::memcpy(b.data() + load_u64(b.data() + e + ent::offset) + 4, &value, 4);  // element [1]
    test::reseal_all(b);
    const std::string err = open_error(b);
    EXPECT_NE(err.find(std::string("tensor '") + name + "'[1]"), std::string::npos) << err;
  }
  auto b = bytes_;
  test::reseal_all(b);  // the resealer itself leaves a valid file valid
  write_bytes(path_, b);
  EXPECT_TRUE(WeightFile::open(path_).is_ok());
}

// ---- writer ---------------------------------------------------------------------------------------------------
TEST(WeightFileWriter, RejectsWrongTensorsAndIncompleteFiles) {
  const std::string p = temp_path("writer");
  auto w = WeightFileWriter::create(p, tiny_config());
  ASSERT_TRUE(w.is_ok()) << w.message();
  std::vector<uint8_t> buf(1 << 16);
  Status s = (*w)->add("not.a.tensor", DType::f32, Layout::row_major, {4}, buf.data(), 16);
  EXPECT_NE(s.message().find("not part of this config"), std::string::npos);
  s = (*w)->add("enc.pos", DType::f32, Layout::row_major, {5, 16}, buf.data(), 5 * 16 * 4);
  EXPECT_NE(s.message().find("expected dtype 0 layout 0 shape [4,16]"), std::string::npos) << s.message();
  s = (*w)->add("enc.pos", DType::f32, Layout::row_major, {4, 16}, buf.data(), 4 * 16 * 4 - 4);
  EXPECT_NE(s.message().find("nbytes"), std::string::npos) << s.message();
  EXPECT_TRUE((*w)->add("enc.ln.w", DType::f32, Layout::row_major, {16}, buf.data(), 64).is_ok());
  s = (*w)->add("enc.ln.w", DType::f32, Layout::row_major, {16}, buf.data(), 64);
  EXPECT_NE(s.message().find("written twice"), std::string::npos);
  s = (*w)->finish();
  EXPECT_NE(s.message().find("never written"), std::string::npos);
  EXPECT_NE(s.message().find("enc.patch.w"), std::string::npos) << s.message();
  w->reset();
  EXPECT_FALSE(WeightFile::open(p).is_ok());  // nothing was renamed into place
}

TEST(WeightFileWriter, RefusesInvalidConfig) {
  ModelConfig c = tiny_config();
  c.predictor.dim_head = 7;
  auto w = WeightFileWriter::create(temp_path("badcfg"), c);
  ASSERT_FALSE(w.is_ok());
  EXPECT_NE(w.message().find("dim_head = 7"), std::string::npos) << w.message();
}

// ---- writer and the file system --------------------------------------------------------------------------------
namespace fs = std::filesystem;

// Files in dir whose name starts with prefix.
std::vector<std::string> files_starting(const std::string& dir, const std::string& prefix) {
  std::vector<std::string> r;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().filename().string().rfind(prefix, 0) == 0) r.push_back(e.path().filename().string());
  return r;
}

struct TempDir {
  std::string path = fs::path(test::temp_path("wdir")).replace_extension("").string();
  TempDir() { fs::create_directories(path); }
  ~TempDir() { fs::remove_all(path); }
};

// The old PATH.tmp (O_CREAT|O_TRUNC, following symlinks) overwrote a symlink's target, deleted an unrelated
// PATH.tmp and was renamed over whatever PATH was. Now: a random ".NAME.tmp-XXXXXX" created O_EXCL, nothing else
// touched, and a destination that is not a regular file refused.
TEST(WeightFileWriter, LeavesAnUnrelatedTmpAndItsSymlinkTargetAlone) {
  TempDir d;
  const std::string out = d.path + "/m.lwm", victim = d.path + "/victim";
  write_bytes(victim, {1, 2, 3});
  ASSERT_EQ(::symlink(victim.c_str(), (out + ".tmp").c_str()), 0);  // the old fixed temporary name
  write_tiny_file(out, tiny_config());
  EXPECT_TRUE(WeightFile::open(out).is_ok());
  EXPECT_EQ(read_bytes(victim), (std::vector<uint8_t>{1, 2, 3}));
  EXPECT_TRUE(fs::is_symlink(out + ".tmp"));
  EXPECT_TRUE(files_starting(d.path, ".m.lwm.tmp").empty());
  struct stat st {};
  ASSERT_EQ(::stat(out.c_str(), &st), 0);
  const mode_t um = ::umask(0);
  ::umask(um);
  EXPECT_EQ(st.st_mode & 0777, 0644u & ~um);
}

TEST(WeightFileWriter, DestinationThatIsNotARegularFileIsRefusedAndKept) {
  TempDir d;
  const std::string victim = d.path + "/victim";
  write_bytes(victim, {9});
  const std::string link = d.path + "/link.lwm", dir = d.path + "/dir.lwm", fifo = d.path + "/fifo.lwm";
  ASSERT_EQ(::symlink(victim.c_str(), link.c_str()), 0);
  fs::create_directory(dir);
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  for (auto [p, what] : {std::pair<std::string, const char*>{link, "a symbolic link"}, {dir, "a directory"},
                         {fifo, "a FIFO"}}) {
    auto w = WeightFileWriter::create(p, tiny_config());
    ASSERT_FALSE(w.is_ok()) << p;
    EXPECT_NE(w.message().find(std::string("exists and is ") + what + ", not a regular file"), std::string::npos)
        << w.message();
  }
  EXPECT_TRUE(fs::is_symlink(link));
  EXPECT_TRUE(fs::is_directory(dir));
  EXPECT_TRUE(fs::is_fifo(fifo));
  EXPECT_EQ(read_bytes(victim), (std::vector<uint8_t>{9}));
  // An existing regular file is replaced (re-exporting over the previous model).
  write_bytes(d.path + "/old.lwm", {7, 7});
  write_tiny_file(d.path + "/old.lwm", tiny_config());
  EXPECT_TRUE(WeightFile::open(d.path + "/old.lwm").is_ok());
}

TEST(WeightFileWriter, TemporaryIsExclusiveUnpredictableAndRemovedOnFailure) {
  TempDir d;
  const std::string out = d.path + "/m.lwm";
  const ModelConfig cfg = tiny_config();
  {
    auto a = WeightFileWriter::create(out, cfg);
    auto b = WeightFileWriter::create(out, cfg);  // two writers to one destination: two temporaries
    ASSERT_TRUE(a.is_ok() && b.is_ok());
    const auto tmps = files_starting(d.path, ".m.lwm.tmp-");
    ASSERT_EQ(tmps.size(), 2u);
    EXPECT_NE(tmps[0], tmps[1]);
    EXPECT_FALSE(fs::exists(out));
    EXPECT_TRUE((*a)->finish().is_ok() == false);  // nothing written: refused
  }  // destroyed unfinished
  EXPECT_TRUE(files_starting(d.path, ".m.lwm.tmp").empty());
  EXPECT_FALSE(fs::exists(out));
  // remove_unfinished_outputs() (what lewam-export's signal handler calls) deletes a live writer's temporary.
  auto c = WeightFileWriter::create(out, cfg);
  ASSERT_TRUE(c.is_ok());
  ASSERT_EQ(files_starting(d.path, ".m.lwm.tmp-").size(), 1u);
  remove_unfinished_outputs();
  EXPECT_TRUE(files_starting(d.path, ".m.lwm.tmp").empty());
}

TEST(WeightFileWriter, FailedExportLeavesThePreviousModelInPlace) {
  TempDir d;
  const std::string out = d.path + "/m.lwm";
  write_tiny_file(out, tiny_config());
  const auto before = read_bytes(out);
  {
    auto w = WeightFileWriter::create(out, tiny_config());
    ASSERT_TRUE(w.is_ok());
    EXPECT_FALSE((*w)->finish().is_ok());  // tensors missing
  }
  EXPECT_EQ(read_bytes(out), before);
  EXPECT_TRUE(files_starting(d.path, ".m.lwm.tmp").empty());
}

// ---- validate_config / expected_tensors -------------------------------------------------------------------------
TEST(ValidateConfig, ImpossibleConfigsNameTheField) {
  EXPECT_TRUE(validate_config(ModelConfig{}).is_ok()) << validate_config(ModelConfig{}).message();
  struct Case {
    const char* want;
    void (*mutate)(ModelConfig&);
  };
  const Case cases[] = {
      {"grid_h * grid_w", [](ModelConfig& c) { c.predictor.grid_h = 8; }},
      {"fusion_layers = 24, expected encoder.layers = 32", [](ModelConfig& c) { c.predictor.fusion_layers = 24; }},
      {"dim_head = 81", [](ModelConfig& c) { c.predictor.dim_head = 81; }},
      {"dim_head = 4", [](ModelConfig& c) { c.predictor.dim_head = 4; }},
      {"rope split", [](ModelConfig& c) { c.predictor.rope_dt = 28, c.predictor.rope_dw = 26; }},
      {"encoder.hidden = 1280 is not divisible by encoder.heads = 12", [](ModelConfig& c) { c.encoder.heads = 12; }},
      {"encoder.image_size = 230", [](ModelConfig& c) { c.encoder.image_size = 230; }},
      {"context_length", [](ModelConfig& c) { c.encoder.image_size = 196; }},
      {"encoder.channels = 4", [](ModelConfig& c) { c.encoder.channels = 4; }},
      {"canvas.wrist_w", [](ModelConfig& c) { c.canvas.wrist_w = 150; }},
      {"schedule.steps = 0", [](ModelConfig& c) { c.schedule.steps = 0; }},
      {"schedule.shift", [](ModelConfig& c) { c.schedule.shift = -1.0f; }},
      {"execute_steps = 40", [](ModelConfig& c) { c.execute_steps = 40; }},
      {"encoder.ln_eps", [](ModelConfig& c) { c.encoder.ln_eps = 0.0f; }},
      {"weight_dtype = 5", [](ModelConfig& c) { c.weight_dtype = static_cast<WeightDtype>(5); }},
      {"encoder.layers = 100000", [](ModelConfig& c) { c.encoder.layers = 100000; }},
  };
  for (const auto& k : cases) {
    ModelConfig c;
    k.mutate(c);
    const Status s = validate_config(c);
    ASSERT_FALSE(s.is_ok()) << k.want;
    EXPECT_NE(s.message().find(k.want), std::string::npos) << s.message();
  }
  ModelConfig off;
  off.predictor.fusion_enabled = 0;
  off.predictor.fusion_layers = 0;  // irrelevant when fusion is off
  EXPECT_TRUE(validate_config(off).is_ok()) << validate_config(off).message();
}

// int8 files: the action ends' matrices are written in bf16; the f32 of the first int8 files is still accepted.
TEST(ExpectedTensors, Int8ActionEndsAreBf16AndAcceptF32) {
  ModelConfig c;
  c.weight_dtype = WeightDtype::int8;
  size_t ends = 0;
  for (const auto& s : expected_tensors(c)) {
    const bool end = (s.name.rfind("aproj.", 0) == 0 || s.name.rfind("ahead.", 0) == 0) && s.layout == Layout::panel16;
    if (!end) {
      EXPECT_FALSE(s.also.has_value()) << s.name;
      continue;
    }
    ++ends;
    EXPECT_EQ(s.dtype, DType::bf16) << s.name;
    EXPECT_TRUE(s.accepts(DType::f32)) << s.name;
    EXPECT_FALSE(s.accepts(DType::i8)) << s.name;
  }
  EXPECT_EQ(ends, 4u);
}

TEST(ExpectedTensors, ReleasedArchitectureTable) {
  const ModelConfig c;  // defaults = the released model
  const auto t = expected_tensors(c);
  // encoder 3 + 12/layer + 2; fuse 3; proj/heads 12; task + time 2; predictor 13/layer + 2; rope 2; sched 3; action 2;
  // then the optional world-model group: mask token, query positions, head 4, its rope 2
  EXPECT_EQ(t.size(), 3 + 12 * 32 + 2 + 3 + 12 + 2 + 13 * 12 + 2 + 2 + 3 + 2 + 8);
  size_t optional = 0;
  for (size_t i = 0; i < t.size(); ++i)
    if (t[i].optional) {
      ++optional;
      EXPECT_EQ(t[i].name.rfind("future.", 0), 0u) << t[i].name;
      EXPECT_GE(i, t.size() - 8) << "the optional group comes last";
    }
  EXPECT_EQ(optional, 8u);
  auto find = [&](const std::string& n) -> const TensorSpec* {
    for (const auto& s : t)
      if (s.name == n) return &s;
    return nullptr;
  };
  ASSERT_NE(find("enc.patch.w"), nullptr);
  EXPECT_EQ(find("enc.patch.w")->shape, (std::vector<uint64_t>{1280, 588}));
  EXPECT_EQ(find("enc.31.qkv.w")->shape, (std::vector<uint64_t>{3840, 1280}));
  EXPECT_EQ(find("enc.31.qkv.w")->layout, Layout::panel16);
  EXPECT_EQ(find("pred.11.qkv.w")->shape, (std::vector<uint64_t>{3840, 1280}));
  EXPECT_EQ(find("rope.cos")->shape, (std::vector<uint64_t>{288, 40}));
  EXPECT_EQ(find("time.emb")->shape, (std::vector<uint64_t>{11, 1280}));
  EXPECT_EQ(find("fuse.weights")->shape, (std::vector<uint64_t>{32, 1280}));
  EXPECT_EQ(find("sched.sigmas")->shape, (std::vector<uint64_t>{11}));
  ModelConfig off = c;
  off.predictor.fusion_enabled = 0;
  for (const auto& s : expected_tensors(off)) EXPECT_NE(s.name.rfind("fuse.", 0), 0u) << s.name;
  ModelConfig b = c;
  b.weight_dtype = WeightDtype::bf16;
  for (const auto& s : expected_tensors(b))
    EXPECT_EQ(s.dtype == DType::bf16, s.layout == Layout::panel16) << s.name;
}

TEST(RopeSplit, SpecTable) {
  const std::pair<uint32_t, RopeSplit> table[] = {
      {64, {20, 22, 22}}, {80, {26, 26, 28}}, {96, {32, 32, 32}}, {128, {42, 42, 44}}, {48, {16, 16, 16}}};
  for (const auto& [dh, want] : table) {
    auto s = rope_split(dh);
    ASSERT_TRUE(s.is_ok()) << dh;
    EXPECT_EQ(s->t, want.t) << dh;
    EXPECT_EQ(s->h, want.h) << dh;
    EXPECT_EQ(s->w, want.w) << dh;
  }
  EXPECT_FALSE(rope_split(81).is_ok());
  EXPECT_FALSE(rope_split(4).is_ok());
}

TEST(ConfigCodec, EveryFieldSurvivesAndEncodingIsLittleEndian) {
  ModelConfig c = tiny_config(WeightDtype::bf16);
  c.action_mode = ActionMode::delta_joints;
  c.arena_bytes = 0x0102030405060708ull;
  c.predictor.rope_theta = 12345.5f;
  c.schedule.shift = 3.0f;
  const auto b = encode_config(c);
  ASSERT_EQ(b.size(), kConfigBytesV1);
  EXPECT_EQ(load_u32(b.data()), 1u);  // weight_dtype first
  EXPECT_EQ(b[b.size() - 8], 0x08);   // arena_bytes last, little-endian
  EXPECT_EQ(b[b.size() - 1], 0x01);
  const ModelConfig d = decode_config(b.data(), b.size());
  EXPECT_EQ(encode_config(d), b);
  EXPECT_EQ(d.predictor.rope_theta, 12345.5f);
  EXPECT_EQ(d.action_mode, ActionMode::delta_joints);
}

}  // namespace
// view_bytes(): open()'s validation on bytes in memory. Same verdicts and messages (with the given name), tensor data
// pointing into the caller's bytes, and the caller's bytes untouched.
TEST_F(WeightFileTest, ViewBytesValidatesLikeOpen) {
  auto r = WeightFile::view_bytes(bytes_.data(), bytes_.size(), "in-memory.lwm");
  ASSERT_TRUE(r.is_ok()) << r.message();
  const WeightFile& f = **r;
  EXPECT_EQ(f.path(), "in-memory.lwm");
  EXPECT_EQ(f.file_bytes(), bytes_.size());
  for (const auto& [name, data] : written_) {
    const TensorView* t = f.find(name);
    ASSERT_NE(t, nullptr) << name;
    EXPECT_EQ(static_cast<const uint8_t*>(t->data), bytes_.data() + t->offset) << name;
    EXPECT_EQ(std::memcmp(t->data, data.data(), data.size()), 0) << name;
  }
  // A corrupted copy: the same error as open() gives for the same bytes, only the name differs.
  auto b = bytes_;
  const uint32_t i = entry_index(b, "pred.0.fc1.w");
  b[load_u64(b.data() + entry_offset(b, i) + ent::offset) + 3] ^= 0x01;
  const std::string from_file = open_error(b);
  auto v = WeightFile::view_bytes(b.data(), b.size(), bad_);
  ASSERT_FALSE(v.is_ok());
  EXPECT_EQ(v.message(), from_file);
  for (size_t cut : {size_t{0}, size_t{100}, b.size() / 2}) {
    auto t = WeightFile::view_bytes(b.data(), cut, "cut.lwm");
    ASSERT_FALSE(t.is_ok()) << cut;
    EXPECT_NE(t.message().find("truncated"), std::string::npos) << cut << ": " << t.message();
  }
  EXPECT_FALSE(WeightFile::view_bytes(nullptr, 4096, "null.lwm").is_ok());
}

}  // namespace lewam::format
