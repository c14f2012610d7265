// Helpers of the GLES backend tests: weight files (the tiny synthetic model, or a random model of any config) and
// comparisons.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "lewam/format/model_config.h"
#include "lewam/format/weight_file.h"

namespace lewam::gles_test {

struct Model {
  std::string path;
  std::unique_ptr<format::WeightFile> file;
};

// The tiny synthetic model (what `lewam-export --synthetic tiny --seed S --dtype D` writes), in a temp file.
Model tiny_model(WeightDtype dtype, uint64_t seed = 3);
// A config unlike the tiny one where the kernels' edge cases show: odd GEMM K (action_dim 3), an FFN width (50)
// and widths (28, 36) that are not multiples of 16, 7 encoder heads of 4, 6 predictor heads of 12, horizon 5.
ModelConfig odd_config(WeightDtype dtype);
// A weight file of `cfg` whose every tensor is uniform random (linear weights ±sqrt(3/fan_in), norm weights
// around 1, std > 0); written with format::WeightFileWriter.
Model random_model(const ModelConfig& cfg, uint64_t seed);

// max |got − want| / max |want| (the error relative to the tensor's scale); +inf when a value is not finite or the
// sizes differ.
double rel_err(const std::vector<float>& got, const std::vector<float>& want);

std::string temp_path(const std::string& name);

}  // namespace lewam::gles_test
