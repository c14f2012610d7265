// Weight layout for the GEMM kernels: y[M,N] = x[M,K] · Wᵀ, W given PyTorch-style as [N][K] row-major.
//
// The layouts (PANEL16, row-major), their packed sizes, the packing and the bf16 conversions belong to the weight-file
// format, which sits below the kernels: they are defined in lewam/format/panel16.h (lewam_format). This header names
// them in lewam::kernels, where the kernels and their callers use them (lewam::kernels::Layout::panel16,
// kernels::packed_bytes(), kernels::pack_panel16_bf16(), kernels::f32_to_bf16(), ...): the same entities, not copies.
#pragma once

#include "lewam/format/panel16.h"

namespace lewam::kernels {

using format::kPanel;
using format::Layout;
using format::PackedShape;
using format::packed_shape;
using format::packed_shape_i8;
using format::packed_bytes;
using format::pack_panel16_f32;
using format::pack_panel16_bf16;
using format::packed_at_f32;
using format::packed_at_bf16;
using format::packed_at_i8;
using format::quantize_panel16_i8;
using format::f32_to_bf16;
using format::bf16_to_f32;

}  // namespace lewam::kernels
