// The graph's binding check on its own: what Policy::create() verifies about a weight file before it creates a
// backend (the config is consistent, and every tensor the graph reads is present with its dtype, layout and shape).
// Cheap (no backend, no activation memory): the fuzz-weight-file target and tools use it.
#pragma once

#include "lewam/format/weight_file.h"
#include "lewam/status.h"

namespace lewam::model {

Status check_graph_bindings(const format::WeightFile& file);

}  // namespace lewam::model
