// Upstream (diffusers LeWAMModel + transformers IJepaModel) tensor names and shapes implied by a config.
#pragma once

#include <string>
#include <vector>

#include "lewam/exporter/export.h"

namespace lewam::exporter {

struct RequiredTensor {
  std::string name;
  std::vector<uint64_t> shape;
  std::string hint;  // how the shape follows from the config, for error messages
};

std::vector<RequiredTensor> required_tensors(Component c, const ModelConfig& cfg, bool qkv_bias);
// Tensors the upstream checkpoint carries but inference never uses (accepted, skipped).
bool known_unused(Component c, const std::string& name);
bool encoder_qkv_bias(const Checkpoint& ck);
std::string shape_string(const std::vector<uint64_t>& s);

}  // namespace lewam::exporter
