// lewam.Policy: the runtime's Policy for Python. Inputs are checked here (type, dtype, shape, memory layout, finite
// noise) so a mistake is a TypeError / ValueError naming the argument; the runtime's own refusals and failures
// become lewam.Error with its message. Pixels are read in place: an array the runtime cannot read as it is gets an
// error, never a silent copy.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "bindings.h"
#include "lewam/format/weight_file.h"
#include "lewam/kernels/kernels.h"
#include "lewam/model/limits.h"
#include "lewam/policy.h"

namespace lewam::python {
namespace {

std::string type_name(const py::handle& h) { return py::str(py::type::of(h).attr("__name__")); }

std::string shape_of(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

// The three camera images: uint8 (H, W, 3) RGB, 4:3, pixels packed within a row (rows may be padded, as a crop of a
// wider array is).
ImageView image_view(const py::handle& obj, const char* role) {
  const std::string what = std::string(role) + " image";
  if (!py::isinstance<py::array>(obj))
    throw py::type_error(what + ": expected a numpy.ndarray of uint8 (H, W, 3), got " + type_name(obj));
  const auto a = py::reinterpret_borrow<py::array>(obj);
  if (!a.dtype().is(py::dtype::of<uint8_t>()))
    throw py::type_error(what + ": dtype " + std::string(py::str(a.dtype())) +
                         ", expected uint8 (no conversion is made; convert explicitly if that is meant)");
  if (a.ndim() != 3 || a.shape(2) != 3)
    throw py::value_error(what + ": shape " + shape_of(a) + ", expected (H, W, 3) RGB");
  const py::ssize_t h = a.shape(0), w = a.shape(1);
  if (a.strides(2) != 1 || a.strides(1) != 3 || a.strides(0) < 3 * w)
    throw py::value_error(what + ": its pixels are not packed RGB rows (strides (" + std::to_string(a.strides(0)) +
                          ", " + std::to_string(a.strides(1)) + ", " + std::to_string(a.strides(2)) +
                          ")); pass numpy.ascontiguousarray(image)");
  if (w < 4 || h < 3 || w * 3 != h * 4)
    throw py::value_error(what + ": " + std::to_string(w) + "x" + std::to_string(h) +
                          " is not a 4:3 image (width * 3 must equal height * 4)");
  if (w > model::kMaxCameraWidth || h > model::kMaxCameraHeight)
    throw py::value_error(what + ": " + std::to_string(w) + "x" + std::to_string(h) + " exceeds the runtime's " +
                          std::to_string(model::kMaxCameraWidth) + "x" + std::to_string(model::kMaxCameraHeight));
  return {static_cast<const uint8_t*>(a.data()), static_cast<int>(w), static_cast<int>(h),
          static_cast<int>(a.strides(0))};
}

// A float32 C-contiguous (horizon, action_dim) array: noise (finite) or the output buffer (writeable).
float* matrix(const py::handle& obj, const char* what, int H, int A, bool writeable) {
  const std::string expect = "a C-contiguous float32 numpy.ndarray of shape (" + std::to_string(H) + ", " +
                             std::to_string(A) + ")";
  if (!py::isinstance<py::array>(obj)) throw py::type_error(std::string(what) + ": expected " + expect + ", got " + type_name(obj));
  auto a = py::reinterpret_borrow<py::array>(obj);
  if (!a.dtype().is(py::dtype::of<float>()))
    throw py::type_error(std::string(what) + ": dtype " + std::string(py::str(a.dtype())) + ", expected " + expect);
  if (a.ndim() != 2 || a.shape(0) != H || a.shape(1) != A)
    throw py::value_error(std::string(what) + ": shape " + shape_of(a) + ", expected " + expect);
  if (!(a.flags() & py::array::c_style)) throw py::value_error(std::string(what) + ": not C-contiguous; expected " + expect);
  if (writeable && !a.writeable()) throw py::value_error(std::string(what) + ": the array is read-only");
  return static_cast<float*>(const_cast<void*>(a.data()));
}

class PyPolicy {
 public:
  PyPolicy(const std::string& path, const std::string& backend, int threads, const py::object& isa,
           uint64_t noise_seed) {
    PolicyOptions opt;
    if (!model::backend_kind_from_name(backend, opt.backend))
      throw py::value_error("backend: expected \"auto\", \"cpu\" or \"gles\", got \"" + backend + "\"");
    if (threads < 0 || threads > model::kMaxThreads)
      throw py::value_error("threads: expected 0 (every core, as lewam-run) or 1.." + std::to_string(model::kMaxThreads));
    const int cores = static_cast<int>(std::thread::hardware_concurrency());
    opt.threads = threads > 0 ? threads : std::clamp(cores, 1, model::kMaxThreads);
    opt.noise_seed = noise_seed;
    if (!isa.is_none()) select_isa(py::cast<std::string>(isa));
    Result<std::unique_ptr<Policy>> p = [&] {
      py::gil_scoped_release nogil;
      return Policy::create(path, opt);
    }();
    if (!p) throw Error(p.message());
    policy_ = std::move(p.value());
    auto wf = format::WeightFile::open(path, {.verify_checksums = false, .lock_memory = false});
    if (wf) task_names_ = (*wf)->task_names();
  }

  py::array_t<float> infer(const py::handle& head, const py::handle& left, const py::handle& right,
                           const py::handle& task, const py::handle& noise, const py::handle& out) {
    const ImageView v[3] = {image_view(head, "head"), image_view(left, "left"), image_view(right, "right")};
    const int task_id = resolve(task);
    const int H = policy_->horizon(), A = policy_->action_dim();
    const float* n = nullptr;
    if (!noise.is_none()) {
      n = matrix(noise, "noise", H, A, false);
      for (int i = 0; i < H * A; ++i)
        if (!std::isfinite(n[i])) throw py::value_error("noise: element " + std::to_string(i) + " is not finite");
    }
    py::array_t<float> result = out.is_none() ? py::array_t<float>({H, A}) : py::reinterpret_borrow<py::array_t<float>>(out);
    float* dst = matrix(result, "out", H, A, true);
    Busy busy(busy_, "infer()");
    InferStatus st;
    {
      py::gil_scoped_release nogil;
      st = policy_->infer(v[0], v[1], v[2], task_id, n, dst);
    }
    if (st == InferStatus::backend_failed)
      throw Error(std::string("inference failed: ") + to_string(st) + ": " + policy_->backend_failure());
    if (st != InferStatus::ok) throw Error(std::string("inference failed: ") + to_string(st));
    return result;
  }

  py::array_t<float> draw_noise() {
    py::array_t<float> a({policy_->horizon(), policy_->action_dim()});
    Busy busy(busy_, "draw_noise()");
    policy_->draw_noise(a.mutable_data());
    return a;
  }
  void reseed_noise(uint64_t seed) {
    Busy busy(busy_, "reseed_noise()");
    policy_->reseed_noise(seed);
  }
  py::dict last_timings() const {
    const StageTimings& t = policy_->last_timings();
    py::dict d;
    d["preprocess_ms"] = t.preprocess_ns / 1e6;
    d["encoder_ms"] = t.encoder_ns / 1e6;
    d["adafuse_ms"] = t.adafuse_ns / 1e6;
    d["vision_proj_ms"] = t.vision_proj_ns / 1e6;
    d["prefill_ms"] = t.prefill_ns / 1e6;
    d["steps_ms"] = t.steps_ns / 1e6;
    py::list steps;
    for (uint32_t k = 0; k < policy_->config().schedule.steps && k < 64; ++k) steps.append(t.step_ns[k] / 1e6);
    d["step_ms"] = steps;
    d["total_ms"] = t.total_ns / 1e6;
    return d;
  }
  int task_id(const py::handle& task) const { return resolve(task); }
  const Policy& policy() const { return *policy_; }
  const std::vector<std::string>& task_names() const { return task_names_; }

 private:
  // One call at a time: a second thread gets lewam.Error instead of racing the runtime's buffers.
  struct Busy {
    std::atomic<bool>& flag;
    Busy(std::atomic<bool>& f, const char* what) : flag(f) {
      if (flag.exchange(true))
        throw Error(std::string("Policy.") + what + " called while another thread is inside infer() on the same "
                    "Policy: a Policy runs one inference at a time (use one Policy per thread)");
    }
    ~Busy() { flag.store(false); }
  };
  static void select_isa(const std::string& name) {
    kernels::Isa isa;
    if (!kernels::isa_from_name(name.c_str(), isa))
      throw py::value_error("isa: expected portable, avx2, avx512f, avx512bf16, neon or neonbf16, got \"" + name + "\"");
    for (kernels::Isa s : kernels::supported_isas())
      if (s == isa) return kernels::set_isa(isa);
    throw py::value_error("isa \"" + name + "\": this CPU does not support it");
  }
  int resolve(const py::handle& task) const {
    const uint32_t n = policy_->config().predictor.num_tasks;
    if (py::isinstance<py::bool_>(task)) throw py::type_error("task: expected an int id or a task name, got bool");
    if (py::isinstance<py::int_>(task)) {
      const long long id = py::cast<long long>(task);
      if (id < 0 || id >= n)
        throw py::value_error("task " + std::to_string(id) + " is out of range: the model has " + std::to_string(n) +
                              " tasks (0.." + std::to_string(n - 1) + ")");
      return static_cast<int>(id);
    }
    if (!py::isinstance<py::str>(task)) throw py::type_error("task: expected an int id or a task name, got " + type_name(task));
    auto r = format::resolve_task(py::cast<std::string>(task), task_names_, n);
    if (!r) throw py::value_error(r.message());
    return *r;
  }
  std::unique_ptr<Policy> policy_;
  std::vector<std::string> task_names_;
  std::atomic<bool> busy_{false};
};

}  // namespace

void bind_policy(py::module_& m) {
  py::class_<PyPolicy>(m, "Policy", "A LeWAM policy loaded from a .lwm weight file (docs/python.md).")
      .def(py::init<const std::string&, const std::string&, int, const py::object&, uint64_t>(), py::arg("path"),
           py::arg("backend") = "auto", py::arg("threads") = 0, py::arg("isa") = py::none(),
           py::arg("noise_seed") = 42)
      .def("infer", &PyPolicy::infer, py::arg("head"), py::arg("left"), py::arg("right"), py::arg("task"),
           py::arg("noise") = py::none(), py::arg("out") = py::none(),
           "One action chunk (horizon, action_dim) float32, de-normalised, from three uint8 (H, W, 3) RGB 4:3 images.")
      .def("draw_noise", &PyPolicy::draw_noise, "The next noise infer(noise=None) would draw (advances the stream).")
      .def("reseed_noise", &PyPolicy::reseed_noise, py::arg("seed"), "Restart the built-in noise stream at seed.")
      .def("last_timings", &PyPolicy::last_timings, "Stage timings of the last infer(), milliseconds.")
      .def("task_id", &PyPolicy::task_id, py::arg("task"), "The id of a task name (or the checked id).")
      .def_property_readonly("horizon", [](const PyPolicy& p) { return p.policy().horizon(); })
      .def_property_readonly("action_dim", [](const PyPolicy& p) { return p.policy().action_dim(); })
      .def_property_readonly("config", [](const PyPolicy& p) { return config_dict(p.policy().config()); })
      .def_property_readonly("backend", [](const PyPolicy& p) { return p.policy().backend_name(); })
      .def_property_readonly("task_names", [](const PyPolicy& p) { return p.task_names(); });
}

}  // namespace lewam::python
