// Shared declarations of the lewam native module (_lewam): the exception type and the parts each source binds.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <stdexcept>
#include <string>

#include "lewam/format/model_config.h"

namespace lewam::python {

namespace py = pybind11;

// Raised as lewam.Error (a RuntimeError) carrying the runtime's own message.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

py::dict config_dict(const ModelConfig& c);
void bind_policy(py::module_& m);
void bind_files(py::module_& m);  // export(), inspect()

}  // namespace lewam::python
