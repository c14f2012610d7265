// Which backend runs a Policy's graph: the one piece of the backend seam a Policy user names. The interface itself
// (Backend, Buf, View, Epi, ModelDims) is an implementation header of lewam_model (src/backend.h).
#pragma once

#include <cstdint>
#include <string>

namespace lewam::model {

// cpu, gles, or automatic: GLES when a hardware GPU (not a software renderer) offers EGL + GLES 3.1, else CPU.
enum class BackendKind : uint8_t { cpu, gles, automatic };
const char* to_string(BackendKind k);
// "cpu" | "gles" | "auto"; false on anything else.
bool backend_kind_from_name(const std::string& s, BackendKind& out);

}  // namespace lewam::model
