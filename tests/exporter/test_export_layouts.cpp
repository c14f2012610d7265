// The checkpoint layouts users have: a predictor saved in shards (save_pretrained above its shard size), the action
// statistics in a separate file (--stats), the I-JEPA encoder from a transformers folder (--encoder), the task
// names of task_name_to_id.json (--tasks). The export must not depend on where the tensors came from: the file is
// byte-identical to the one-folder layout's. And each way such a layout can be broken gets its own error.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>

#include "lewam/exporter/export.h"
#include "lewam/exporter/safetensors.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "tiny_checkpoint.h"

namespace lewam {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
void put(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }

// The tensors of a safetensors file as writer entries (F32 checkpoints: exact).
std::vector<test::StEntry> entries_of(const std::string& path) {
  auto f = exporter::SafetensorsFile::open(path);
  EXPECT_TRUE(f.is_ok()) << f.message();
  std::vector<test::StEntry> out;
  for (const auto& t : (*f)->tensors()) {
    test::StEntry e{t.name, t.dtype, t.shape, std::vector<float>(t.elements)};
    exporter::SafetensorsFile::to_f32(t, e.values.data());
    out.push_back(std::move(e));
  }
  return out;
}

class LayoutTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = test::temp_dir("layouts");
    one_ = root_ + "/one";
    test::write_tiny_checkpoint(one_, spec_);
    json tasks = json::object();
    for (uint32_t i = 0; i < spec_.NT; ++i) tasks["task_" + std::string(1, char('a' + i))] = i;
    tasks_ = root_ + "/task_name_to_id.json";
    put(tasks_, tasks.dump());
    // The split layout: predictor in two shards, no stats/, no vision_encoder/.
    split_ = root_ + "/split";
    for (const char* d : {"", "/predictor", "/scheduler"}) fs::create_directories(split_ + d);
    for (const char* f : {"/model_index.json", "/predictor/config.json", "/scheduler/scheduler_config.json"})
      fs::copy_file(one_ + f, split_ + f);
    auto all = entries_of(one_ + "/predictor/diffusion_pytorch_model.safetensors");
    shards_[0].assign(all.begin(), all.begin() + all.size() / 2);
    shards_[1].assign(all.begin() + all.size() / 2, all.end());
    write_shards();
    encoder_ = root_ + "/ijepa";
    fs::copy(one_ + "/vision_encoder", encoder_, fs::copy_options::recursive);
    stats_ = root_ + "/dataset_stats.json";
    fs::copy_file(one_ + "/stats/dataset_stats.json", stats_);
  }
  void TearDown() override { test::remove_tree(root_); }

  void write_shards() {
    json map = json::object();
    for (int s = 0; s < 2; ++s) {
      const std::string name = "diffusion_pytorch_model-0000" + std::to_string(s + 1) + "-of-00002.safetensors";
      ASSERT_TRUE(test::write_safetensors(split_ + "/predictor/" + name, shards_[s]));
      for (const auto& e : shards_[s]) map[e.name] = name;
    }
    put(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json",
        json{{"metadata", {{"total_size", 0}}}, {"weight_map", map}}.dump(1));
  }
  // Exports dir with opt to a file; returns its bytes, or "" and the error in err.
  std::string export_bytes(const std::string& dir, const exporter::CheckpointOptions& opt, std::string& err) {
    auto ck = exporter::load_checkpoint_dir(dir, opt);
    if (!ck) return err = ck.message(), "";
    const std::string out = root_ + "/out-" + std::to_string(n_++) + ".lwm";
    auto rep = exporter::export_model(*ck, out, {});
    if (!rep) return err = rep.message(), "";
    return slurp(out);
  }
  exporter::CheckpointOptions split_options() const { return {stats_, encoder_, tasks_}; }

  test::TinySpec spec_;
  std::string root_, one_, split_, encoder_, stats_, tasks_;
  std::vector<test::StEntry> shards_[2];
  int n_ = 0;
};

TEST_F(LayoutTest, ShardedStatsEncoderAndTasksExportTheSameBytesAsOneFolder) {
  std::string err;
  const std::string one = export_bytes(one_, {"", "", tasks_}, err);
  ASSERT_FALSE(one.empty()) << err;
  const std::string split = export_bytes(split_, split_options(), err);
  ASSERT_FALSE(split.empty()) << err;
  EXPECT_TRUE(one == split) << "the split layout's file differs from the one-folder layout's";
  // The names made it into the file, and they are what changed it from a names-less export.
  const std::string plain = export_bytes(one_, {}, err);
  ASSERT_FALSE(plain.empty()) << err;
  EXPECT_NE(plain, one);
  auto f = format::WeightFile::open(root_ + "/out-0.lwm");
  ASSERT_TRUE(f.is_ok()) << f.message();
  EXPECT_EQ((*f)->version_minor(), format::kTaskNamesMinor);
  ASSERT_EQ((*f)->task_names().size(), spec_.NT);
  EXPECT_EQ((*f)->task_names()[1], "task_b");
}

TEST_F(LayoutTest, MissingShard) {
  fs::remove(split_ + "/predictor/diffusion_pytorch_model-00002-of-00002.safetensors");
  std::string err;
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("missing shard " + split_ + "/predictor/diffusion_pytorch_model-00002-of-00002.safetensors"),
            std::string::npos) << err;
}

TEST_F(LayoutTest, TensorStoredInTwoShards) {
  const std::string twice = shards_[0].front().name;
  shards_[1].push_back(shards_[0].front());
  write_shards();  // the index maps it to the second shard, the first shard holds it too
  std::string err;
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("tensor '" + twice + "' is stored in two shards"), std::string::npos) << err;
  // A tensor the index does not list at all.
  json idx = json::parse(slurp(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json"));
  idx["weight_map"].erase(twice);
  put(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json", idx.dump());
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("tensor '" + twice + "' is not listed in"), std::string::npos) << err;
  // The same tensor listed twice in the index itself.
  put(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json",
      R"({"weight_map": {"a": "x.safetensors", "a": "y.safetensors"}})");
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("duplicate key \"a\""), std::string::npos) << err;
}

TEST_F(LayoutTest, IndexNamesATensorItsShardLacks) {
  json idx = json::parse(slurp(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json"));
  idx["weight_map"]["ghost.weight"] = "diffusion_pytorch_model-00001-of-00002.safetensors";
  put(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json", idx.dump());
  std::string err;
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("tensor 'ghost.weight' is not in the shard"), std::string::npos) << err;
  idx["weight_map"]["ghost.weight"] = "../elsewhere.safetensors";
  put(split_ + "/predictor/diffusion_pytorch_model.safetensors.index.json", idx.dump());
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find("expected the file name of a shard in the same folder"), std::string::npos) << err;
}

TEST_F(LayoutTest, StatsOfTheWrongWidth) {
  json st = json::parse(slurp(stats_));
  st["action"]["default"]["global_std"].push_back(1.0);
  put(stats_, st.dump());
  std::string err;
  EXPECT_TRUE(export_bytes(split_, split_options(), err).empty());
  EXPECT_NE(err.find(stats_ + ": [\"action\"][\"default\"][\"global_std\"] has " + std::to_string(spec_.A + 1) +
                     " values, expected action_dim = " + std::to_string(spec_.A)),
            std::string::npos) << err;
}

TEST_F(LayoutTest, MissingFoldersSayWhichOptionSuppliesThem) {
  std::string err;
  EXPECT_TRUE(export_bytes(split_, {}, err).empty());
  EXPECT_NE(err.find("needs --encoder DIR"), std::string::npos) << err;
  EXPECT_NE(err.find("needs --stats FILE"), std::string::npos) << err;
}

TEST_F(LayoutTest, TaskFiles) {
  std::vector<std::string> names;
  put(tasks_, R"({"a": 0, "b": 0})");
  EXPECT_NE(exporter::read_task_names(tasks_, names).message().find("\"a\" and \"b\" both have task id 0"),
            std::string::npos);
  put(tasks_, R"({"a": 0, "b": 1})");  // spec_.NT = 3 tasks
  std::string err;
  EXPECT_TRUE(export_bytes(one_, {"", "", tasks_}, err).empty());
  EXPECT_NE(err.find("2 task names for a model with num_tasks = 3"), std::string::npos) << err;
  put(tasks_, R"({"a": 0, "12": 1, "c": 2})");
  EXPECT_TRUE(export_bytes(one_, {"", "", tasks_}, err).empty());
  EXPECT_NE(err.find("would read as a task id"), std::string::npos) << err;
}

TEST(ResolveTask, IdsNamesAndTheirErrors) {
  const std::vector<std::string> names = {"beat_block_hammer", "stack_blocks"};
  EXPECT_EQ(*format::resolve_task("1", names, 2), 1);
  EXPECT_EQ(*format::resolve_task("stack_blocks", names, 2), 1);
  EXPECT_EQ(*format::resolve_task("0", {}, 2), 0);
  EXPECT_NE(format::resolve_task("2", names, 2).message().find("out of range"), std::string::npos);
  EXPECT_NE(format::resolve_task("nope", names, 2).message().find("the weight file knows: beat_block_hammer, stack_blocks"),
            std::string::npos);
  EXPECT_NE(format::resolve_task("stack_blocks", {}, 2).message().find("stores no task names"), std::string::npos);
}

}  // namespace
}  // namespace lewam
