// The scalar arguments of each GLES kernel, defined once.
//
// LEWAM_GLES_ARGS_<KERNEL>(U, F) lists the kernel's uint arguments U(NAME) in slot order, then its float arguments
// F(NAME). From that one list come both sides:
// - the C++ struct the backend fills by name (designated initialisers: a misspelt or misordered argument does not
//   compile, nor, under GCC's -Wextra -Werror, a missing one) and packs into the uniform arrays of a dispatch
//   (pack());
// - the shader's "#define NAME u[slot]" / "#define NAME uf[slot]" lines and the uniform array declarations
//   (kernel_arg_defines in gles_shaders.cpp), which every kernel body reads its arguments through.
// A kernel's source names its argument struct (KernelSource::args), and a dispatch with another kernel's struct is
// refused, so the two sides cannot drift apart.
#pragma once

#include <cstdint>
#include <type_traits>

namespace lewam::model::gles {

constexpr int kMaxUintArgs = 16;   // uniform uint u[16]
constexpr int kMaxFloatArgs = 4;   // uniform float uf[4]

// A uint argument: any integer or enumeration converts (to 32 bits, the width of the shader's offsets and sizes).
struct U32 {
  uint32_t v = 0;
  constexpr U32() = default;
  template <class T>
    requires(std::is_integral_v<T> || std::is_enum_v<T>)
  constexpr U32(T x) : v(static_cast<uint32_t>(x)) {}  // NOLINT(google-explicit-constructor): by design
};

// The values of one dispatch, in slot order.
struct PackedArgs {
  uint32_t u[kMaxUintArgs] = {};
  float f[kMaxFloatArgs] = {};
  int nu = 0, nf = 0;
};

// The names of a kernel's arguments, in slot order (for the shader's #defines).
struct KernelArgNames {
  const char* const* u;
  int nu;
  const char* const* f;
  int nf;
};
using ArgNamesFn = const KernelArgNames& (*)() noexcept;

#define LEWAM_GLES_ARGS_GEMM(U, F) \
  U(M) U(N) U(K) U(KP) U(X_OFF) U(LDX) U(Y_OFF) U(LDY) U(GATE_OFF) U(BIAS_OFF) U(OP)
#define LEWAM_GLES_ARGS_LAYERNORM(U, F) \
  U(ROWS) U(N) U(X_OFF) U(LDX) U(Y_OFF) U(LDY) U(W_OFF) U(B_OFF) U(SHIFT_OFF) U(SCALE_OFF) F(EPS)
#define LEWAM_GLES_ARGS_FUSE(U, F) U(ROWS) U(N) U(F_OFF) U(LDF) U(A_OFF) U(LDA) U(W_OFF) U(FIRST) F(EPS)
#define LEWAM_GLES_ARGS_COND_EMBED(U, F) U(ROWS) U(N) U(C_OFF) U(LDC) U(T_OFF) U(K_OFF)
#define LEWAM_GLES_ARGS_ADD_TABLE(U, F) U(ROWS) U(N) U(Y_OFF) U(LDY) U(T_OFF)
#define LEWAM_GLES_ARGS_PATCHIFY(U, F) U(S) U(PS) U(GRID) U(IMG_OFF) U(P_OFF) U(LDP) U(CH)
#define LEWAM_GLES_ARGS_ATTN_SCORES(U, F) \
  U(TQ) U(TK) U(DH) U(Q_OFF) U(LDQ) U(QH) U(K_OFF) U(LDK) U(KH) U(S_LD) U(S_H)
#define LEWAM_GLES_ARGS_SOFTMAX(U, F) U(ROWS) U(TQ) U(TK) U(S_LD) U(S_H) U(VB) U(VS) F(SCALE)
#define LEWAM_GLES_ARGS_ATTN_PV(U, F) \
  U(TQ) U(TK) U(DH) U(O_OFF) U(LDO) U(OH) U(V_OFF) U(LDV) U(VH) U(S_LD) U(S_H) U(VB) U(VS)
#define LEWAM_GLES_ARGS_QK_NORM_ROPE(U, F)                                                                      \
  U(T) U(I) U(HEADS) U(DH) U(QKV_OFF) U(LD) U(QW_OFF) U(KW_OFF) U(COS_OFF) U(SIN_OFF) U(TOK0) U(RDT) U(RDH) \
  U(RDW) U(TAB_LD) F(EPS)
#define LEWAM_GLES_ARGS_KV_WRITE(U, F) U(T) U(I) U(DH) U(QKV_OFF) U(LD) U(LAYER_OFF) U(CAP) U(TOK0) U(HEADS)
#define LEWAM_GLES_ARGS_AXPY(U, F) U(N) U(X_OFF) U(V_OFF) F(DT)
#define LEWAM_GLES_ARGS_GUIDED(U, F) \
  U(ROWS) U(COLS) U(X_OFF) U(LDX) U(V_OFF) U(LDV) U(Y_OFF) U(LDY) U(W_OFF) F(SIGMA) F(G) F(DT)
#define LEWAM_GLES_ARGS_FILL(U, F) U(N) U(OFF) F(VALUE)

#define LEWAM_GLES_ARG_U_MEMBER(n) U32 n;
#define LEWAM_GLES_ARG_F_MEMBER(n) float n = 0.0f;
#define LEWAM_GLES_ARG_SKIP(n)
#define LEWAM_GLES_ARG_NAME(n) #n,
#define LEWAM_GLES_ARG_COUNT(n) +1
#define LEWAM_GLES_ARG_PACK_U(n) p.u[p.nu++] = n.v;
#define LEWAM_GLES_ARG_PACK_F(n) p.f[p.nf++] = n;

// struct Type: one member per argument of LIST, names() for the shader side, pack() for the dispatch.
#define LEWAM_GLES_DECLARE_ARGS(Type, LIST)                                                                    \
  struct Type {                                                                                                \
    LIST(LEWAM_GLES_ARG_U_MEMBER, LEWAM_GLES_ARG_F_MEMBER)                                                     \
    static constexpr int kU = 0 LIST(LEWAM_GLES_ARG_COUNT, LEWAM_GLES_ARG_SKIP);                               \
    static constexpr int kF = 0 LIST(LEWAM_GLES_ARG_SKIP, LEWAM_GLES_ARG_COUNT);                               \
    static_assert(kU <= kMaxUintArgs && kF <= kMaxFloatArgs, #Type ": more arguments than uniform slots");    \
    static const KernelArgNames& names() noexcept {                                                            \
      static constexpr const char* u[] = {LIST(LEWAM_GLES_ARG_NAME, LEWAM_GLES_ARG_SKIP) nullptr};             \
      static constexpr const char* f[] = {LIST(LEWAM_GLES_ARG_SKIP, LEWAM_GLES_ARG_NAME) nullptr};             \
      static constexpr KernelArgNames n{u, kU, f, kF};                                                         \
      return n;                                                                                                \
    }                                                                                                          \
    void pack(PackedArgs& p) const noexcept { LIST(LEWAM_GLES_ARG_PACK_U, LEWAM_GLES_ARG_PACK_F) }             \
  };

LEWAM_GLES_DECLARE_ARGS(GemmArgs, LEWAM_GLES_ARGS_GEMM)
LEWAM_GLES_DECLARE_ARGS(LayernormArgs, LEWAM_GLES_ARGS_LAYERNORM)
LEWAM_GLES_DECLARE_ARGS(FuseArgs, LEWAM_GLES_ARGS_FUSE)
LEWAM_GLES_DECLARE_ARGS(CondEmbedArgs, LEWAM_GLES_ARGS_COND_EMBED)
LEWAM_GLES_DECLARE_ARGS(AddTableArgs, LEWAM_GLES_ARGS_ADD_TABLE)
LEWAM_GLES_DECLARE_ARGS(PatchifyArgs, LEWAM_GLES_ARGS_PATCHIFY)
LEWAM_GLES_DECLARE_ARGS(AttnScoresArgs, LEWAM_GLES_ARGS_ATTN_SCORES)
LEWAM_GLES_DECLARE_ARGS(SoftmaxArgs, LEWAM_GLES_ARGS_SOFTMAX)
LEWAM_GLES_DECLARE_ARGS(AttnPvArgs, LEWAM_GLES_ARGS_ATTN_PV)
LEWAM_GLES_DECLARE_ARGS(QkNormRopeArgs, LEWAM_GLES_ARGS_QK_NORM_ROPE)
LEWAM_GLES_DECLARE_ARGS(KvWriteArgs, LEWAM_GLES_ARGS_KV_WRITE)
LEWAM_GLES_DECLARE_ARGS(AxpyArgs, LEWAM_GLES_ARGS_AXPY)
LEWAM_GLES_DECLARE_ARGS(GuidedArgs, LEWAM_GLES_ARGS_GUIDED)
LEWAM_GLES_DECLARE_ARGS(FillArgs, LEWAM_GLES_ARGS_FILL)

}  // namespace lewam::model::gles
