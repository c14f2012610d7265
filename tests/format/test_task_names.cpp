// Format 1.3's task names: written only when given (files without stay 1.0 byte for byte), read back, and every
// malformed task-name section refused by name, with the config CRC re-sealed so the section's own checks run.
#include <gtest/gtest.h>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "tiny_file.h"

namespace lewam::format {
namespace {

using test::read_bytes;
using test::reseal_metadata;
using test::write_bytes;

class TaskNamesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = test::temp_path("names");
    test::write_tiny_file(path_, test::tiny_config(), 1, names_);
    bytes_ = read_bytes(path_);
  }
  void TearDown() override { std::remove(path_.c_str()); }
  std::string open_error(const std::vector<uint8_t>& b) {
    write_bytes(path_, b);
    auto r = WeightFile::open(path_, {.verify_checksums = false, .lock_memory = false});
    return r ? std::string() : r.message();
  }
  uint8_t* section(std::vector<uint8_t>& b) { return b.data() + kHeaderBytes + kConfigBytesV1; }

  std::vector<std::string> names_ = {"beat_block_hammer", "stack_blocks"};  // tiny_config has 2 tasks
  std::string path_;
  std::vector<uint8_t> bytes_;
};

TEST_F(TaskNamesTest, WrittenAsVersion13AndReadBack) {
  auto r = WeightFile::open(path_);
  ASSERT_TRUE(r.is_ok()) << r.message();
  EXPECT_EQ((*r)->version_minor(), kTaskNamesMinor);
  EXPECT_EQ((*r)->task_names(), names_);
  const uint32_t section_bytes = load_u32(bytes_.data() + hdr::task_names_bytes);
  EXPECT_EQ(section_bytes, encode_task_names(names_).size());
  EXPECT_EQ(load_u32(bytes_.data() + hdr::config_bytes), kConfigBytesV1 + section_bytes);
  // Without names: 1.0, the reserved bytes zero, no names.
  const std::string plain = test::temp_path("plain");
  test::write_tiny_file(plain, test::tiny_config(), 1);
  auto p = WeightFile::open(plain);
  ASSERT_TRUE(p.is_ok()) << p.message();
  EXPECT_EQ((*p)->version_minor(), 0);
  EXPECT_TRUE((*p)->task_names().empty());
  EXPECT_EQ(load_u32(read_bytes(plain).data() + hdr::task_names_bytes), 0u);
  std::remove(plain.c_str());
}

TEST_F(TaskNamesTest, WriterRefusesBadNames) {
  const std::string p = test::temp_path("bad");
  for (const auto& [names, want] : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {{"a"}, "1 task names for a model with num_tasks = 2"},
           {{"a", "a"}, "also names task 0"},
           {{"a", "12"}, "would read as a task id"},
           {{"a", "two words"}, "printable ASCII without spaces"},
           {{"a", ""}, "must have 1..64 bytes"},
           {{"a", std::string(65, 'x')}, "must have 1..64 bytes"}}) {
    auto w = WeightFileWriter::create(p, test::tiny_config(), names);
    ASSERT_FALSE(w.is_ok());
    EXPECT_NE(w.message().find(want), std::string::npos) << w.message();
  }
}

TEST_F(TaskNamesTest, MalformedSectionsAreRefused) {
  {
    auto b = bytes_;
    store_u32(section(b), 3);  // count != num_tasks
    reseal_metadata(b);
    EXPECT_NE(open_error(b).find("lists 3 names, num_tasks = 2"), std::string::npos) << open_error(b);
  }
  {
    auto b = bytes_;
    store_u16(section(b) + 4, 200);  // the first name runs past the section
    reseal_metadata(b);
    EXPECT_NE(open_error(b).find("run past its end"), std::string::npos) << open_error(b);
  }
  {
    auto b = bytes_;
    section(b)[4 + 2] = 0x07;  // a non-printable byte in "beat_block_hammer"
    reseal_metadata(b);
    EXPECT_NE(open_error(b).find("printable ASCII"), std::string::npos) << open_error(b);
  }
  {
    auto b = bytes_;
    const uint32_t n = load_u32(b.data() + hdr::task_names_bytes);
    store_u32(b.data() + hdr::task_names_bytes, n + 4);  // longer than config_bytes allows
    reseal_metadata(b);
    EXPECT_NE(open_error(b).find("config_bytes"), std::string::npos) << open_error(b);
  }
  {
    auto b = bytes_;
    const uint32_t n = load_u32(b.data() + hdr::task_names_bytes);
    section(b)[n - 1] = 0xff;  // the last padding byte (37 bytes of names padded to 40)
    reseal_metadata(b);
    EXPECT_NE(open_error(b).find("non-zero padding byte"), std::string::npos) << open_error(b);
  }
}

TEST_F(TaskNamesTest, OlderMinorIgnoresTheField) {
  // A 1.0 file whose reserved field happens to be non-zero: the field means nothing before 1.3.
  const std::string plain = test::temp_path("older");
  test::write_tiny_file(plain, test::tiny_config(), 1);
  auto b = read_bytes(plain);
  store_u32(b.data() + hdr::task_names_bytes, 16);
  reseal_metadata(b);
  write_bytes(plain, b);
  auto r = WeightFile::open(plain, {.verify_checksums = false, .lock_memory = false});
  ASSERT_TRUE(r.is_ok()) << r.message();
  EXPECT_TRUE((*r)->task_names().empty());
  std::remove(plain.c_str());
}

}  // namespace
}  // namespace lewam::format
