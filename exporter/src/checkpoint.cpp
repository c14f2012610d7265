// Checkpoint directory loading, config parsing/cross-checking and the tensor inventory check.
#include <cmath>
#include <filesystem>
#include <map>
#include <set>
#include <unordered_map>
#include <unordered_set>

#include "lewam/exporter/export.h"
#include "lewam/exporter/safetensors.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "strict_io.h"
#include "upstream.h"

namespace lewam::exporter {

using nlohmann::json;

std::string shape_string(const std::vector<uint64_t>& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) {
    if (i) r += ",";
    r += std::to_string(s[i]);
  }
  return r + "]";
}

// ---------------------------------------------------------------------------------------------------------------
namespace {

Result<json> read_json(const std::string& path) {
  std::string text, err;
  if (!detail::read_regular_file(path, text, err)) {
    if (err.rfind("cannot open", 0) == 0) err += " (missing from the checkpoint directory?)";
    return Result<json>::failure(path + ": " + err);
  }
  json j;
  if (!detail::parse_json_strict(text.data(), text.data() + text.size(), j, err))
    return Result<json>::failure(path + ": malformed JSON: " + err);
  return j;
}

class SafetensorsSource final : public TensorSource {
 public:
  struct Where {
    const SafetensorsFile* file;
    const StTensor* tensor;
  };
  std::vector<std::unique_ptr<SafetensorsFile>> files[2];
  std::string described[2];  // the single file, or the shard index
  std::vector<SourceTensorInfo> infos[2];
  std::unordered_map<std::string, Where> by_name[2];

  // Names are taken with strip_prefix removed; "layernorm.weight" next to "ijepa.layernorm.weight" would be two
  // tensors under one name (the later silently winning), so that is an error naming both. Across shards the same
  // name twice is an error too.
  Status add(Component c, std::unique_ptr<SafetensorsFile> f, const std::string& strip_prefix) {
    const int i = static_cast<int>(c);
    for (const auto& t : f->tensors()) {
      std::string n = t.name;
      if (!strip_prefix.empty() && n.rfind(strip_prefix, 0) == 0) n = n.substr(strip_prefix.size());
      if (auto [it, fresh] = by_name[i].emplace(n, Where{f.get(), &t}); !fresh) {
        const std::string& other = it->second.tensor->name;
        if (it->second.file != f.get())
          return Status::error("tensor '" + t.name + "' is in two shards, " + it->second.file->path() + " and " +
                               f->path() + ": each tensor must be stored once");
        return Status::error(f->path() + ": tensors '" + other + "' and '" + t.name + "' both name '" + n +
                             "' once the '" + strip_prefix + "' prefix is dropped: keep one of them");
      }
      infos[i].push_back({n, t.dtype, t.convertible, t.shape});
    }
    if (described[i].empty()) described[i] = f->path();
    files[i].push_back(std::move(f));
    return Status::ok();
  }
  const std::vector<SourceTensorInfo>& list(Component c) const override { return infos[static_cast<int>(c)]; }
  Status read_f32(Component c, const std::string& name, float* dst, uint64_t count) override {
    const int i = static_cast<int>(c);
    auto it = by_name[i].find(name);
    if (it == by_name[i].end()) return Status::error(described[i] + ": tensor '" + name + "' not found");
    const StTensor& t = *it->second.tensor;
    if (!t.convertible || t.elements != count)
      return Status::error(it->second.file->path() + ": tensor '" + name + "' cannot be read as " +
                           std::to_string(count) + " floats");
    SafetensorsFile::to_f32(t, dst);
    return Status::ok();
  }
  void release(Component c, const std::string& name) override {
    const int i = static_cast<int>(c);
    auto it = by_name[i].find(name);
    if (it != by_name[i].end()) it->second.file->release(*it->second.tensor);
  }
  std::string describe(Component c) const override { return described[static_cast<int>(c)]; }
};

// A component's weights: BASE.safetensors, or else the shards BASE.safetensors.index.json lists in its weight_map
// (tensor → shard file in the same folder). Every listed tensor must be in the shard the map names, and every
// tensor of a shard must be listed.
Status open_component(SafetensorsSource& src, Component c, const std::string& folder, const std::string& base,
                      const std::string& strip_prefix) {
  const std::string single = folder + "/" + base + ".safetensors", index = single + ".index.json";
  std::error_code ec;
  if (std::filesystem::exists(single, ec) || !std::filesystem::exists(index, ec)) {
    auto f = SafetensorsFile::open(single);
    if (!f) return Status::error(f.message() + (std::filesystem::exists(folder, ec) ? "" : " (folder missing)"));
    return src.add(c, std::move(*f), strip_prefix);
  }
  auto j = read_json(index);
  if (!j) return j.status();
  if (!j->is_object() || !j->contains("weight_map") || !(*j)["weight_map"].is_object())
    return Status::error(index + ": expected an object with a \"weight_map\" object (tensor name → shard file)");
  std::map<std::string, std::set<std::string>> shards;  // shard file → tensors listed for it
  for (const auto& [tensor, shard] : (*j)["weight_map"].items()) {
    if (!shard.is_string() || shard.get<std::string>().empty() ||
        shard.get<std::string>().find('/') != std::string::npos)
      return Status::error(index + ": weight_map[\"" + tensor + "\"] = " + shard.dump() +
                           ": expected the file name of a shard in the same folder");
    shards[shard.get<std::string>()].insert(tensor);
  }
  if (shards.empty()) return Status::error(index + ": weight_map lists no tensors");
  for (const auto& [shard, listed] : shards) {
    const std::string path = folder + "/" + shard;
    if (!std::filesystem::exists(path, ec))
      return Status::error(index + ": missing shard " + path + " (listed for " + std::to_string(listed.size()) +
                           " tensors, e.g. '" + *listed.begin() + "')");
    auto f = SafetensorsFile::open(path);
    if (!f) return f.status();
    for (const std::string& t : listed)
      if (!(*f)->find(t)) return Status::error(path + ": tensor '" + t + "' is not in the shard " + index + " names");
    for (const auto& t : (*f)->tensors()) {
      if (listed.count(t.name)) continue;
      const auto& map = (*j)["weight_map"];
      if (map.contains(t.name))
        return Status::error(path + ": tensor '" + t.name + "' is stored in two shards: " + index + " lists it in " +
                             map[t.name].get<std::string>() + " (each tensor must be stored once)");
      return Status::error(path + ": tensor '" + t.name + "' is not listed in " + index);
    }
    if (Status s = src.add(c, std::move(*f), strip_prefix); !s) return s;
  }
  src.described[static_cast<int>(c)] = index;
  return Status::ok();
}

}  // namespace

Status read_task_names(const std::string& path, std::vector<std::string>& names) {
  names.clear();
  auto j = read_json(path);
  if (!j) return j.status();
  if (!j->is_object() || j->empty())
    return Status::error(path + ": expected a JSON object {\"task_name\": id, ...} (task_name_to_id.json)");
  std::map<int64_t, std::string> by_id;
  for (const auto& [name, id] : j->items()) {
    if (!id.is_number_integer() || id.get<int64_t>() < 0 || id.get<int64_t>() > 65535)
      return Status::error(path + ": \"" + name + "\": " + id.dump() + ", expected a task id 0..65535");
    if (auto [it, fresh] = by_id.emplace(id.get<int64_t>(), name); !fresh)
      return Status::error(path + ": \"" + it->second + "\" and \"" + name + "\" both have task id " + id.dump());
  }
  for (const auto& [id, name] : by_id) {
    if (id != static_cast<int64_t>(names.size()))
      return Status::error(path + ": no task has id " + std::to_string(names.size()) +
                           " (ids must be 0..count-1, each once)");
    names.push_back(name);
  }
  return Status::ok();
}

Status replace_stats(Checkpoint& ck, const std::string& path) {
  auto j = read_json(path);
  if (!j) return j.status();
  if (!j->is_object()) return Status::error(path + ": expected a JSON object at top level");
  ck.stats = std::move(*j);
  ck.stats_path = path;
  return Status::ok();
}

Result<Checkpoint> load_checkpoint_dir(const std::string& dir_in, const CheckpointOptions& opt) {
  using R = Result<Checkpoint>;
  std::string dir = dir_in;
  while (dir.size() > 1 && dir.back() == '/') dir.pop_back();
  Checkpoint ck;
  ck.origin = dir;
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec))
    return R::failure("checkpoint " + dir + ": not a directory (expected the upstream layout: model_index.json, "
                      "predictor/, vision_encoder/, scheduler/, stats/)");
  std::string encoder_dir = opt.encoder.empty() ? dir + "/vision_encoder" : opt.encoder;
  while (encoder_dir.size() > 1 && encoder_dir.back() == '/') encoder_dir.pop_back();
  ck.model_index_path = dir + "/model_index.json";
  ck.predictor_path = dir + "/predictor/config.json";
  ck.encoder_path = encoder_dir + "/config.json";
  ck.scheduler_path = dir + "/scheduler/scheduler_config.json";
  ck.stats_path = opt.stats.empty() ? dir + "/stats/dataset_stats.json" : opt.stats;
  std::vector<std::string> errs;
  auto load = [&](const std::string& p, json& dst, const char* hint) {
    auto r = read_json(p);
    if (!r) errs.push_back(r.message() + (std::filesystem::exists(p, ec) ? "" : hint));
    else if (!r->is_object()) errs.push_back(p + ": expected a JSON object at top level");
    else dst = std::move(*r);
  };
  const char* none = "";
  load(ck.model_index_path, ck.model_index, none);
  load(ck.predictor_path, ck.predictor, none);
  load(ck.encoder_path, ck.encoder, opt.encoder.empty() ? " (a checkpoint without vision_encoder/ needs --encoder "
                                                          "DIR, a transformers I-JEPA folder)" : none);
  load(ck.scheduler_path, ck.scheduler, none);
  load(ck.stats_path, ck.stats, opt.stats.empty() ? " (a checkpoint without stats/ needs --stats FILE)" : none);
  if (!opt.tasks.empty())
    if (Status s = read_task_names(opt.tasks, ck.task_names); !s) errs.push_back(s.message());
  auto src = std::make_unique<SafetensorsSource>();
  if (Status s = open_component(*src, Component::predictor, dir + "/predictor", "diffusion_pytorch_model", ""); !s)
    errs.push_back(s.message());
  if (Status s = open_component(*src, Component::encoder, encoder_dir, "model", "ijepa."); !s)
    errs.push_back(s.message());
  if (!errs.empty()) {
    std::string m = "checkpoint " + dir + ": ";
    for (size_t i = 0; i < errs.size(); ++i) {
      if (i) m += "; ";
      m += errs[i];
    }
    return R::failure(m);
  }
  ck.tensors = std::move(src);
  return R(std::move(ck));
}

// ---------------------------------------------------------------------------------------------------------------
namespace {

// Field access with type checks; every problem is appended to errs naming file and key.
struct Fields {
  const json& j;
  std::string file;
  std::vector<std::string>& errs;

  const json* get(const char* key) const {
    auto it = j.find(key);
    return it == j.end() ? nullptr : &*it;
  }
  uint32_t u32(const char* key, std::optional<uint32_t> def) const {
    const json* v = get(key);
    if (!v || v->is_null()) {
      if (def) return *def;
      errs.push_back(file + ": missing required field '" + key + "'");
      return 0;
    }
    if (!v->is_number_integer() || v->get<int64_t>() < 0 || v->get<int64_t>() > int64_t(UINT32_MAX)) {
      errs.push_back(file + ": field '" + key + "' = " + v->dump() + ", expected a non-negative integer");
      return 0;
    }
    return static_cast<uint32_t>(v->get<int64_t>());
  }
  double num(const char* key, std::optional<double> def) const {
    const json* v = get(key);
    if (!v || v->is_null()) {
      if (def) return *def;
      errs.push_back(file + ": missing required field '" + key + "'");
      return 0;
    }
    if (!v->is_number()) {
      errs.push_back(file + ": field '" + key + "' = " + v->dump() + ", expected a number");
      return 0;
    }
    return v->get<double>();
  }
  bool boolean(const char* key, bool def) const {
    const json* v = get(key);
    if (!v || v->is_null()) return def;
    if (!v->is_boolean()) {
      errs.push_back(file + ": field '" + key + "' = " + v->dump() + ", expected true or false");
      return def;
    }
    return v->get<bool>();
  }
  std::optional<std::string> str(const char* key) const {
    const json* v = get(key);
    if (!v || v->is_null()) return std::nullopt;
    if (!v->is_string()) {
      errs.push_back(file + ": field '" + key + "' = " + v->dump() + ", expected a string");
      return std::nullopt;
    }
    return v->get<std::string>();
  }
};

}  // namespace

bool encoder_qkv_bias(const Checkpoint& ck) {
  auto it = ck.encoder.find("qkv_bias");
  return it == ck.encoder.end() || !it->is_boolean() || it->get<bool>();
}

namespace {

// vision_encoder/config.json (transformers IJepaConfig; defaults are IJepaConfig's).
void encoder_config(const Checkpoint& ck, EncoderConfig& e, std::vector<std::string>& errs) {
  const Fields ef{ck.encoder, ck.encoder_path, errs};
  e.hidden = ef.u32("hidden_size", 768);
  e.layers = ef.u32("num_hidden_layers", 12);
  e.heads = ef.u32("num_attention_heads", 12);
  e.mlp = ef.u32("intermediate_size", 3072);
  e.image_size = ef.u32("image_size", 224);
  e.patch_size = ef.u32("patch_size", 16);
  e.channels = ef.u32("num_channels", 3);
  e.ln_eps = static_cast<float>(ef.num("layer_norm_eps", 1e-12));
  e.image_mean = 0.5f;  // hard-coded in LeWAM's adapter (not the processor config)
  e.image_std = 0.5f;
  if (auto act = ef.str("hidden_act"); act && *act != "gelu")
    errs.push_back(ck.encoder_path + ": hidden_act = \"" + *act +
                   "\", expected \"gelu\" (exact erf GELU is the only activation the runtime implements)");
  if (e.channels != 3)
    errs.push_back(ck.encoder_path + ": num_channels = " + std::to_string(e.channels) + ", expected 3 (RGB)");
  (void)ef.boolean("qkv_bias", true);
  if (e.heads && e.hidden % e.heads != 0)
    errs.push_back(ck.encoder_path + ": hidden_size = " + std::to_string(e.hidden) +
                   " is not num_attention_heads * head_dim (not divisible by " + std::to_string(e.heads) + ")");

}

// predictor/config.json (LeWAMModel; defaults are the constructor's).
void predictor_config(const Checkpoint& ck, ModelConfig& c, std::vector<std::string>& errs) {
  const Fields pf{ck.predictor, ck.predictor_path, errs};
  const EncoderConfig& e = c.encoder;
  PredictorConfig& p = c.predictor;
  if (auto cls = pf.str("_class_name"); cls && *cls != "LeWAMModel")
    errs.push_back(ck.predictor_path + ": _class_name = \"" + *cls + "\", expected \"LeWAMModel\"");
  const uint32_t input_dim = pf.u32("input_dim", 256);
  const uint32_t token_dim = pf.u32("token_dim", input_dim);  // None → input_dim
  p.token_dim = token_dim;
  const uint32_t vhd = pf.u32("vision_hidden_dim", 256), ahd = pf.u32("action_hidden_dim", 256);
  if (vhd != token_dim || ahd != token_dim)
    errs.push_back(ck.predictor_path + ": vision_hidden_dim = " + std::to_string(vhd) + ", action_hidden_dim = " +
                   std::to_string(ahd) + ", token_dim = " + std::to_string(token_dim) +
                   " (token_dim null means input_dim): all three must be equal");
  const uint32_t vmd = pf.u32("vision_mlp_dim", 1024), amd = pf.u32("action_mlp_dim", 1024);
  if (vmd != amd)
    errs.push_back(ck.predictor_path + ": vision_mlp_dim = " + std::to_string(vmd) + " != action_mlp_dim = " +
                   std::to_string(amd) + " (must be equal)");
  p.mlp = vmd;
  p.depth = pf.u32("depth", 12);
  p.heads = pf.u32("heads", 8);
  p.dim_head = pf.u32("dim_head", 64);
  const uint32_t block = pf.u32("action_block_size", 1), ntrans = pf.u32("num_transition", 1);
  p.horizon = block * ntrans;
  p.action_dim = pf.u32("action_dim", 256);
  p.num_tasks = pf.u32("num_tasks", 1);
  p.context_length = pf.u32("context_length", 196);
  p.grid_h = pf.u32("grid_h", 14);
  p.grid_w = pf.u32("grid_w", 14);
  p.rope_theta = static_cast<float>(pf.num("rope_theta", 10000.0));
  p.fusion_enabled = pf.boolean("vision_feature_fusion_enabled", false) ? 1 : 0;
  p.fusion_layers = p.fusion_enabled ? pf.u32("vision_feature_fusion_num_layers", 0) : 0;
  if (auto split = format::rope_split(p.dim_head)) {
    p.rope_dt = split->t;
    p.rope_dh = split->h;
    p.rope_dw = split->w;
  }
  if (input_dim != e.hidden)
    errs.push_back(ck.predictor_path + ": input_dim = " + std::to_string(input_dim) + ", but " + ck.encoder_path +
                   " hidden_size = " + std::to_string(e.hidden) + " (vision_proj consumes encoder tokens)");
  if (p.fusion_enabled && p.fusion_layers != e.layers)
    errs.push_back(ck.predictor_path + ": vision_feature_fusion_num_layers = " + std::to_string(p.fusion_layers) +
                   ", but " + ck.encoder_path + " num_hidden_layers = " + std::to_string(e.layers) +
                   " (AdaFuse fuses every encoder layer)");

}

// model_index.json: its action_dim / action_horizon must agree with the predictor's. Returns infer_steps.
uint32_t check_model_index(const Checkpoint& ck, const PredictorConfig& p, std::vector<std::string>& errs) {
  const Fields mf{ck.model_index, ck.model_index_path, errs};
  if (ck.model_index.contains("action_dim") && !ck.model_index["action_dim"].is_null()) {
    const uint32_t a = mf.u32("action_dim", 0);
    if (a != p.action_dim)
      errs.push_back(ck.model_index_path + ": action_dim = " + std::to_string(a) + ", but predictor action_dim = " +
                     std::to_string(p.action_dim));
  }
  if (ck.model_index.contains("action_horizon") && !ck.model_index["action_horizon"].is_null()) {
    const uint32_t h = mf.u32("action_horizon", 0);
    if (h != p.horizon)
      errs.push_back(ck.model_index_path + ": action_horizon = " + std::to_string(h) +
                     ", but predictor action_block_size * num_transition = " + std::to_string(p.horizon));
  }
  if (auto et = mf.str("encoder_type"); et && *et != "ijepa")
    errs.push_back(ck.model_index_path + ": encoder_type = \"" + *et + "\", expected \"ijepa\"");

  return mf.u32("infer_steps", 10);
}

// scheduler/scheduler_config.json (FlowMatchEulerDiscreteScheduler) and the schedule the options choose.
void schedule_config(const Checkpoint& ck, const ExportOptions& opt, uint32_t infer_steps, ModelConfig& c,
                     std::vector<std::string>& errs) {
  const auto& p = c.predictor;
  const Fields sf{ck.scheduler, ck.scheduler_path, errs};
  if (auto cls = sf.str("_class_name"); cls && *cls != "FlowMatchEulerDiscreteScheduler")
    errs.push_back(ck.scheduler_path + ": _class_name = \"" + *cls + "\", expected \"FlowMatchEulerDiscreteScheduler\"");
  SchedulerParams sp;
  sp.num_train_timesteps = sf.u32("num_train_timesteps", 1000);
  (void)sf.num("shift", 1.0);  // the stored shift is not used: deployment passes shift=1.0 (see --shift)
  for (const char* flag : {"use_dynamic_shifting", "invert_sigmas", "use_karras_sigmas", "use_exponential_sigmas",
                           "use_beta_sigmas", "stochastic_sampling"})
    if (sf.boolean(flag, false))
      errs.push_back(ck.scheduler_path + ": " + flag + " = true is not supported (the frozen schedule assumes false)");
  if (auto ts = sf.str("time_shift_type"); ts && *ts != "exponential")
    errs.push_back(ck.scheduler_path + ": time_shift_type = \"" + *ts + "\" is not supported");
  if (ck.scheduler.contains("shift_terminal") && !ck.scheduler["shift_terminal"].is_null()) {
    const double st = sf.num("shift_terminal", 0.0);
    if (st != 0.0) sp.shift_terminal = st;
  }
  c.schedule.steps = opt.steps.value_or(infer_steps);
  const double shift = opt.shift.value_or(1.0);
  c.schedule.shift = static_cast<float>(shift);
  c.schedule.num_train_timesteps = sp.num_train_timesteps;
  c.execute_steps = opt.execute_steps.value_or(std::min<uint32_t>(24, p.horizon ? p.horizon : 1));
}

// stats/dataset_stats.json (or --stats): ["action"]["default"] global_mean / global_std, action_dim finite
// numbers each, no negative std.
void check_stats(const Checkpoint& ck, uint32_t action_dim, std::vector<std::string>& errs) {
  const json* node = &ck.stats;
  for (const char* k : {"action", "default"}) {
    if (node && node->is_object() && node->contains(k)) node = &(*node)[k];
    else node = nullptr;
  }
  for (const char* k : {"global_mean", "global_std"}) {
    if (!node || !node->contains(k) || !(*node)[k].is_array()) {
      errs.push_back(ck.stats_path + ": missing [\"action\"][\"default\"][\"" + k + "\"] (array of action_dim numbers)");
      continue;
    }
    const json& a = (*node)[k];
    if (a.size() != action_dim)
      errs.push_back(ck.stats_path + ": [\"action\"][\"default\"][\"" + k + "\"] has " + std::to_string(a.size()) +
                     " values, expected action_dim = " + std::to_string(action_dim));
    const bool is_std = k[7] == 's';
    for (size_t idx = 0; idx < a.size(); ++idx) {
      const json& x = a[idx];
      const std::string at = ck.stats_path + ": [\"action\"][\"default\"][\"" + k + "\"][" + std::to_string(idx) + "]";
      if (!x.is_number() || !std::isfinite(x.get<double>())) {
        errs.push_back(at + " = " + x.dump() + ": expected a finite number");
        break;
      }
      // 0 is a constant action dimension (clipped to 1e-6 below, as upstream); a negative std is a broken file
      // (upstream's clip would silently turn it into 1e-6).
      if (is_std && x.get<double>() < 0.0) {
        errs.push_back(at + " = " + x.dump() + ": a standard deviation cannot be negative");
        break;
      }
    }
  }
}

}  // namespace

Result<ModelConfig> build_config(const Checkpoint& ck, const ExportOptions& opt) {
  std::vector<std::string> errs;
  ModelConfig c;
  c.weight_dtype = opt.dtype;
  c.action_mode = opt.action_mode.value_or(ActionMode::absolute_joints);
  encoder_config(ck, c.encoder, errs);
  predictor_config(ck, c, errs);
  const uint32_t infer_steps = check_model_index(ck, c.predictor, errs);
  schedule_config(ck, opt, infer_steps, c, errs);
  check_stats(ck, c.predictor.action_dim, errs);
  if (!ck.task_names.empty())
    if (Status s = format::check_task_names(ck.task_names, c.predictor.num_tasks); !s)
      errs.push_back("task names: " + s.message());
  const double shift = opt.shift.value_or(1.0);
  if (opt.steps && *opt.steps == 0) errs.push_back("--steps must be >= 1");
  if (!(shift > 0.0) || !std::isfinite(shift)) errs.push_back("--shift must be a finite value > 0");
  if (errs.empty()) {
    if (Status s = format::validate_config(c); !s) errs.push_back(s.message());
  }
  if (!errs.empty()) {
    std::string m = ck.origin + ": " + std::to_string(errs.size()) + " config problem(s): ";
    for (size_t i = 0; i < errs.size(); ++i) {
      if (i) m += "; ";
      m += errs[i];
    }
    return Result<ModelConfig>::failure(m);
  }
  return c;
}

// ---------------------------------------------------------------------------------------------------------------
std::vector<RequiredTensor> required_tensors(Component comp, const ModelConfig& cfg, bool qkv_bias) {
  std::vector<RequiredTensor> r;
  auto add = [&](std::string n, std::vector<uint64_t> s, std::string hint = "") {
    r.push_back({std::move(n), std::move(s), std::move(hint)});
  };
  if (comp == Component::encoder) {
    const auto& e = cfg.encoder;
    const uint64_t E = e.hidden, Fe = e.mlp, ps = e.patch_size, g = e.patch_size ? e.image_size / e.patch_size : 0;
    add("embeddings.patch_embeddings.projection.weight", {E, e.channels, ps, ps}, "hidden_size, 3, patch, patch");
    add("embeddings.patch_embeddings.projection.bias", {E});
    add("embeddings.position_embeddings", {1, g * g, E}, "1, (image_size/patch_size)^2, hidden_size");
    for (uint32_t l = 0; l < e.layers; ++l) {
      const std::string b = "encoder.layer." + std::to_string(l) + ".";
      add(b + "layernorm_before.weight", {E});
      add(b + "layernorm_before.bias", {E});
      for (const char* q : {"query", "key", "value"}) {
        add(b + "attention.attention." + q + ".weight", {E, E});
        if (qkv_bias) add(b + "attention.attention." + q + ".bias", {E});
      }
      add(b + "attention.output.dense.weight", {E, E});
      add(b + "attention.output.dense.bias", {E});
      add(b + "layernorm_after.weight", {E});
      add(b + "layernorm_after.bias", {E});
      add(b + "intermediate.dense.weight", {Fe, E}, "intermediate_size, hidden_size");
      add(b + "intermediate.dense.bias", {Fe});
      add(b + "output.dense.weight", {E, Fe}, "hidden_size, intermediate_size");
      add(b + "output.dense.bias", {E});
    }
    add("layernorm.weight", {E});
    add("layernorm.bias", {E});
    return r;
  }
  const auto& p = cfg.predictor;
  const uint64_t D = p.token_dim, E = cfg.encoder.hidden, A = p.action_dim, F = p.mlp, NT = p.num_tasks;
  const uint64_t I = uint64_t(p.heads) * p.dim_head, T = p.time_freq_dim;
  add("task_embed.weight", {NT, D}, "num_tasks, token_dim");
  add("time_embedder.net.0.weight", {4 * D, T}, "4*token_dim, 256");
  add("time_embedder.net.0.bias", {4 * D});
  add("time_embedder.net.2.weight", {D, 4 * D});
  add("time_embedder.net.2.bias", {D});
  auto mlp = [&](const std::string& b, uint64_t in, uint64_t out, const char* hint0, const char* hint3) {
    add(b + ".net.0.weight", {4 * D, in}, hint0);
    add(b + ".net.0.bias", {4 * D});
    add(b + ".net.3.weight", {out, 4 * D}, hint3);
    add(b + ".net.3.bias", {out});
  };
  mlp("action_proj", A, D, "4*token_dim, action_dim", "token_dim, 4*token_dim");
  mlp("vision_proj", E, D, "4*token_dim, input_dim", "token_dim, 4*token_dim");
  mlp("action_head", D, A, "4*token_dim, token_dim", "action_dim, 4*token_dim");
  for (uint32_t i = 0; i < p.depth; ++i) {
    const std::string b = "transformer.layers." + std::to_string(i) + ".";
    add(b + "attn.norm.weight", {D});
    add(b + "attn.norm.bias", {D});
    add(b + "attn.to_qkv.weight", {3 * I, D}, "3*heads*dim_head, token_dim");
    add(b + "attn.norm_q.weight", {I}, "heads*dim_head");
    add(b + "attn.norm_k.weight", {I}, "heads*dim_head");
    add(b + "attn.to_out.0.weight", {D, I}, "token_dim, heads*dim_head");
    add(b + "attn.to_out.0.bias", {D});
    add(b + "mlp.net.0.weight", {F, D}, "vision_mlp_dim, token_dim");
    add(b + "mlp.net.0.bias", {F});
    add(b + "mlp.net.3.weight", {D, F}, "token_dim, vision_mlp_dim");
    add(b + "mlp.net.3.bias", {D});
    add(b + "adaLN_modulation.1.weight", {6 * D, D}, "6*token_dim, token_dim");
    add(b + "adaLN_modulation.1.bias", {6 * D});
  }
  add("transformer.norm.weight", {D});
  add("transformer.norm.bias", {D});
  if (p.fusion_enabled) {
    add("vision_fuser.layer_logits", {p.fusion_layers, E}, "vision_feature_fusion_num_layers, input_dim");
    add("vision_fuser.post_fusion_norm.weight", {E});
    add("vision_fuser.post_fusion_norm.bias", {E});
  }
  return r;
}

bool known_unused(Component c, const std::string& n) {
  if (c == Component::predictor)
    return n == "mask_token" || n == "query_pos_embed" || n.rfind("next_feature_head.", 0) == 0;
  return n.rfind("pooler.", 0) == 0 || n == "embeddings.mask_token";
}

Status check_tensors(const Checkpoint& ck, const ModelConfig& cfg) {
  std::vector<std::string> errs;
  const bool qkv_bias = encoder_qkv_bias(ck);
  for (Component c : {Component::predictor, Component::encoder}) {
    const std::string file = ck.tensors->describe(c);
    std::unordered_map<std::string, const SourceTensorInfo*> have;
    for (const auto& t : ck.tensors->list(c)) have[t.name] = &t;
    std::unordered_set<std::string> needed;
    for (const auto& req : required_tensors(c, cfg, qkv_bias)) {
      needed.insert(req.name);
      auto it = have.find(req.name);
      if (it == have.end()) {
        errs.push_back(file + ": missing tensor '" + req.name + "' " + shape_string(req.shape));
        continue;
      }
      const SourceTensorInfo& t = *it->second;
      if (t.shape != req.shape)
        errs.push_back(file + ": tensor '" + req.name + "' has shape " + shape_string(t.shape) + ", expected " +
                       shape_string(req.shape) + (req.hint.empty() ? "" : " (" + req.hint + ")"));
      if (!t.convertible)
        errs.push_back(file + ": tensor '" + req.name + "' has dtype " + t.dtype + ", expected F32, BF16 or F16");
    }
    for (const auto& t : ck.tensors->list(c))
      if (!needed.count(t.name) && !known_unused(c, t.name))
        errs.push_back(file + ": unexpected tensor '" + t.name + "' " + shape_string(t.shape) +
                       " (not part of the architecture the configs describe)");
  }
  if (errs.empty()) return Status::ok();
  std::string m = ck.origin + ": checkpoint does not match its configs (" + std::to_string(errs.size()) +
                  " problems): ";
  for (size_t i = 0; i < errs.size(); ++i) {
    if (i) m += "; ";
    if (i == 64) {
      m += "... and " + std::to_string(errs.size() - 64) + " more";
      break;
    }
    m += errs[i];
  }
  return Status::error(m);
}

}  // namespace lewam::exporter
