// lewam.export and lewam.inspect: the exporter library and the weight-file reader, as lewam-export and the runtime
// use them (no second implementation of either).
#include <cstdio>
#include <optional>
#include <string>

#include "bindings.h"
#include "lewam/exporter/export.h"
#include "lewam/format/file_layout.h"
#include "lewam/format/panel16.h"
#include "lewam/format/weight_file.h"

namespace lewam::python {
namespace {

template <typename T>
std::optional<T> opt_cast(const py::object& o) {
  if (o.is_none()) return std::nullopt;
  return py::cast<T>(o);
}

exporter::ExportOptions export_options(const std::string& dtype, const py::object& steps, const py::object& shift,
                                       const py::object& action_mode, const py::object& execute_steps, bool smooth) {
  exporter::ExportOptions o;
  if (dtype == "f32") o.dtype = WeightDtype::f32;
  else if (dtype == "bf16") o.dtype = WeightDtype::bf16;
  else if (dtype == "int8") o.dtype = WeightDtype::int8;
  else throw py::value_error("dtype: expected \"f32\", \"bf16\" or \"int8\", got \"" + dtype + "\"");
  if (auto s = opt_cast<long long>(steps)) {
    if (*s < 1 || *s > 10000) throw py::value_error("steps: expected 1..10000, got " + std::to_string(*s));
    o.steps = static_cast<uint32_t>(*s);
  }
  o.shift = opt_cast<double>(shift);
  if (auto m = opt_cast<std::string>(action_mode)) {
    if (*m == "absolute") o.action_mode = ActionMode::absolute_joints;
    else if (*m == "delta") o.action_mode = ActionMode::delta_joints;
    else throw py::value_error("action_mode: expected \"absolute\" or \"delta\", got \"" + *m + "\"");
  }
  if (auto e = opt_cast<long long>(execute_steps)) {
    if (*e < 1 || *e > 1000000) throw py::value_error("execute_steps: expected 1..1000000, got " + std::to_string(*e));
    o.execute_steps = static_cast<uint32_t>(*e);
  }
  if (smooth && o.dtype != WeightDtype::int8) throw py::value_error("smooth applies to dtype \"int8\" only");
  o.smooth = smooth;
  o.progress = false;
  return o;
}

py::dict export_file(const py::object& checkpoint_dir, const std::string& out_path, const std::string& dtype,
                     const py::object& steps, const py::object& shift, const py::object& action_mode,
                     const py::object& execute_steps, bool smooth, const py::object& stats, const py::object& encoder,
                     const py::object& tasks, const py::object& synthetic, uint64_t seed) {
  const exporter::ExportOptions opt = export_options(dtype, steps, shift, action_mode, execute_steps, smooth);
  exporter::CheckpointOptions copt;
  copt.stats = opt_cast<std::string>(stats).value_or("");
  copt.encoder = opt_cast<std::string>(encoder).value_or("");
  copt.tasks = opt_cast<std::string>(tasks).value_or("");
  const auto kind = opt_cast<std::string>(synthetic);
  if (checkpoint_dir.is_none() == !kind)
    throw py::value_error("export: give exactly one of checkpoint_dir or synthetic=\"tiny\"|\"full\"");
  if (kind && *kind != "tiny" && *kind != "full")
    throw py::value_error("synthetic: expected \"tiny\" or \"full\", got \"" + *kind + "\"");
  if (kind && (!copt.stats.empty() || !copt.encoder.empty()))
    throw py::value_error("stats and encoder apply to a checkpoint_dir only");
  const std::string dir = kind ? "" : py::cast<std::string>(py::str(checkpoint_dir));
  Result<exporter::ExportReport> rep = [&]() -> Result<exporter::ExportReport> {
    py::gil_scoped_release nogil;
    exporter::Checkpoint ck;
    if (kind) {
      ck = exporter::make_synthetic_checkpoint(*kind == "full" ? exporter::SyntheticKind::full
                                                               : exporter::SyntheticKind::tiny, seed);
      if (!copt.tasks.empty())
        if (Status s = exporter::read_task_names(copt.tasks, ck.task_names); !s) return s;
    } else {
      auto r = exporter::load_checkpoint_dir(dir, copt);
      if (!r) return r.status();
      ck = std::move(*r);
    }
    return exporter::export_model(ck, out_path, opt);
  }();
  if (!rep) throw Error(rep.message());
  py::dict d;
  d["path"] = out_path;
  d["config"] = config_dict(rep->config);
  d["parameters"] = rep->parameters;
  d["checkpoint_parameters"] = rep->checkpoint_parameters;
  d["file_bytes"] = rep->file_bytes;
  return d;
}

py::dict header_dict(const format::WeightFile& wf) {
  namespace hdr = format::hdr;
  py::dict h;
  h["version"] = std::to_string(wf.version_major()) + "." + std::to_string(wf.version_minor());
  h["file_bytes"] = wf.file_bytes();
  FILE* f = std::fopen(wf.path().c_str(), "rb");
  uint8_t b[format::kHeaderBytes] = {};
  const bool got = f && std::fread(b, 1, sizeof b, f) == sizeof b;
  if (f) std::fclose(f);
  if (!got) return h;
  h["config_bytes"] = format::load_u32(b + hdr::config_bytes);
  h["data_offset"] = format::load_u64(b + hdr::data_offset);
  h["directory_offset"] = format::load_u64(b + hdr::directory_offset);
  h["tensor_count"] = format::load_u32(b + hdr::tensor_count);
  h["alignment"] = format::load_u32(b + hdr::alignment);
  py::dict crc;
  crc["config"] = format::load_u32(b + hdr::config_crc);
  crc["directory"] = format::load_u32(b + hdr::directory_crc);
  crc["body"] = format::load_u32(b + hdr::body_crc);
  crc["header"] = format::load_u32(b + hdr::header_crc);
  h["crc32c"] = crc;
  return h;
}

py::list stat_values(const format::TensorView* t) {
  py::list l;
  if (!t) return l;
  for (uint64_t i = 0; i < t->elements(); ++i)
    l.append(t->dtype == format::DType::f32 ? t->f32()[i] : format::bf16_to_f32(t->bf16()[i]));
  return l;
}

py::dict inspect_file(const std::string& path, bool verify) {
  Result<std::unique_ptr<format::WeightFile>> r = [&] {
    py::gil_scoped_release nogil;
    return format::WeightFile::open(path, {.verify_checksums = verify, .lock_memory = false});
  }();
  if (!r) throw Error(r.message());
  const format::WeightFile& wf = **r;
  py::list tensors;
  for (const auto& t : wf.tensors()) {
    py::dict e;
    e["name"] = t.name;
    e["dtype"] = t.dtype == format::DType::f32 ? "f32" : t.dtype == format::DType::bf16 ? "bf16" : "i8";
    e["layout"] = t.layout == format::Layout::panel16 ? "panel16" : "row_major";
    py::list shape;
    for (uint32_t k = 0; k < t.ndim; ++k) shape.append(t.shape[k]);
    e["shape"] = py::tuple(shape);
    e["offset"] = t.offset, e["nbytes"] = t.nbytes, e["crc32c"] = t.crc32c;
    tensors.append(e);
  }
  py::dict d, stats;
  d["path"] = path;
  d["header"] = header_dict(wf);
  d["config"] = config_dict(wf.config());
  d["task_names"] = wf.task_names();
  d["tensors"] = tensors;
  d["checksums"] = verify ? "verified" : "not checked";
  stats["mean"] = stat_values(wf.find("action.mean"));
  stats["std"] = stat_values(wf.find("action.std"));
  d["action_stats"] = stats;
  return d;
}

}  // namespace

void bind_files(py::module_& m) {
  m.def("export", &export_file, py::arg("checkpoint_dir"), py::arg("out_path"), py::arg("dtype") = "bf16",
        py::arg("steps") = py::none(), py::arg("shift") = py::none(), py::arg("action_mode") = py::none(),
        py::arg("execute_steps") = py::none(), py::arg("smooth") = false, py::arg("stats") = py::none(),
        py::arg("encoder") = py::none(), py::arg("tasks") = py::none(), py::arg("synthetic") = py::none(),
        py::arg("seed") = 1, "Export an upstream checkpoint (or synthetic=\"tiny\") to a .lwm file, as lewam-export.");
  m.def("inspect", &inspect_file, py::arg("path"), py::arg("verify_checksums") = true,
        "Header, config, task names, tensor directory and action statistics of a .lwm file (checksums verified).");
}

}  // namespace lewam::python
