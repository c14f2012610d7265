// The exact activation arena a model needs, computed from its config alone. The exporter writes the result into the
// file (ModelConfig::arena_bytes); Policy::create() recomputes it, refuses a file that disagrees, and allocates
// exactly this much once. Per-thread scratch is sized for kMaxThreads so the arena does not depend on the pool size.
#pragma once

#include <cstddef>

#include "lewam/format/model_config.h"

namespace lewam::model {

constexpr int kMaxThreads = 16;

size_t plan_arena(const ModelConfig& cfg);

}  // namespace lewam::model
