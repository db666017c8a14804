// Fused multi-head self-attention in bf16 for CPUs with AVX-512-BF16 (issue #44, item 2): the
// C++ twin of scaled_dot_product_attention without mask or dropout, as the decoder's
// SelfAttention runs it in inference, which stays the fallback and the oracle.
//
// Why: the decoder's query self-attention (nano: 4 heads over 2000 queries) was the largest
// operator of every bf16 path, and PyTorch's CPU flash kernel spends most of its time in the
// exponentials of the softmax (16 M per layer), not in the products. Here the two products
// run on vdpbf16ps (bf16 pairs, fp32 accumulation) and the exponential is a polynomial of
// fp32 accuracy (relative error about 2e-7) on 16 lanes.
//
// Layout: q (B, L, C), k and v (B, S, C), head h owning channels [h * D, (h + 1) * D): the
// projections' outputs as they are, no per-head transposes; the output (B, L, C) the same way.
// Per (batch, head), K and V are first packed in pairs along the reduction dimension (the
// operand layout of vdpbf16ps); then each block of query rows computes its whole row of
// scores (S floats per row, in L2), the softmax in fp32, the unnormalised probabilities in
// bf16 (as the flash kernel rounds them) and their product with V, divided by the row sum.

#include "attention.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define MAPTR_HAVE_BF16_ATTENTION 1
// GCC 12's intrinsic headers trip -Wmaybe-uninitialized on their own undefined registers
// where they are inlined (here), so the warning is off for this file.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>
#endif

namespace maptr {

#ifdef MAPTR_HAVE_BF16_ATTENTION

namespace {

constexpr int64_t kLanes = 16;      // fp32 lanes of a zmm register
constexpr int64_t kRowBlock = 32;   // query rows per task
constexpr int64_t kMaxHeadDim = 128;

#define MAPTR_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512vl,avx512dq,avx512bf16")))

// exp(x) for x <= 0 (a score minus its row's maximum); x below -87 gives 0.
MAPTR_BF16_TARGET inline __m512 exp_nonpositive(__m512 x) {
  const __mmask16 tiny = _mm512_cmp_ps_mask(x, _mm512_set1_ps(-87.0f), _CMP_LT_OQ);
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  // r = x - n ln 2 in two steps (Cody-Waite), |r| <= ln 2 / 2.
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428606765330187e-06f), r);
  // Taylor series of e^r to degree 7: truncation below 1e-8 relative on |r| <= 0.347.
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  return _mm512_maskz_mov_ps(static_cast<__mmask16>(~tiny), _mm512_scalef_ps(p, n));
}

MAPTR_BF16_TARGET inline __m512bh as_bh(__m512i x) { return reinterpret_cast<__m512bh>(x); }

struct Packed {
  int64_t keys, keys_pad, dim;
  std::vector<uint32_t> k;  // (keys_pad / 16, dim / 2, 16): pairs of K's channels per key
  std::vector<uint32_t> v;  // (keys_pad / 2, dim): pairs of consecutive keys per channel
};

// K and V of one (batch, head) into the vdpbf16ps operand layouts; padded keys are zero.
void pack(const uint16_t* k, const uint16_t* v, int64_t row_stride, Packed& out) {
  const int64_t keys = out.keys, pad = out.keys_pad, d = out.dim, pairs = d / 2;
  out.k.assign(pad * pairs, 0u);
  out.v.assign(pad / 2 * d, 0u);
  for (int64_t j = 0; j < keys; ++j) {
    const uint16_t* row = k + j * row_stride;
    uint32_t* dst = out.k.data() + (j / kLanes) * pairs * kLanes + j % kLanes;
    for (int64_t p = 0; p < pairs; ++p) {
      uint32_t pair;
      std::memcpy(&pair, row + 2 * p, sizeof(pair));
      dst[p * kLanes] = pair;
    }
  }
  for (int64_t j = 0; j < keys; ++j) {
    const uint16_t* row = v + j * row_stride;
    uint16_t* dst = reinterpret_cast<uint16_t*>(out.v.data() + (j / 2) * d) + j % 2;
    for (int64_t c = 0; c < d; ++c) dst[2 * c] = row[c];
  }
}

// Scores of four query rows against NB blocks of 16 keys from block jb on.
template <int NB>
MAPTR_BF16_TARGET inline void score_tile(const uint32_t* const* qr, const Packed& kv, int64_t jb,
                                         int64_t pairs, int64_t nr, __m512 vscale,
                                         std::vector<float>& scores, int64_t r, int64_t pad) {
  __m512 acc[4][NB];
  for (int i = 0; i < 4; ++i)
    for (int n = 0; n < NB; ++n) acc[i][n] = _mm512_setzero_ps();
  const uint32_t* kb = kv.k.data() + jb * pairs * kLanes;
  for (int64_t p = 0; p < pairs; ++p) {
    __m512i kp[NB];
    for (int n = 0; n < NB; ++n) kp[n] = _mm512_loadu_si512(kb + (n * pairs + p) * kLanes);
    for (int i = 0; i < 4; ++i) {
      const __m512bh a = as_bh(_mm512_set1_epi32(static_cast<int>(qr[i][p])));
      for (int n = 0; n < NB; ++n) acc[i][n] = _mm512_dpbf16_ps(acc[i][n], a, as_bh(kp[n]));
    }
  }
  for (int64_t i = 0; i < nr; ++i) {
    for (int n = 0; n < NB; ++n) {
      _mm512_storeu_ps(scores.data() + (r + i) * pad + (jb + n) * kLanes,
                       _mm512_mul_ps(acc[i][n], vscale));
    }
  }
}

// Query rows [row0, row1) of one (batch, head): q rows at q (stride row_stride), output rows
// at out (same stride). DB: the head's 16-channel blocks (a constant, so that the
// accumulators stay in registers).
template <int DB>
MAPTR_BF16_TARGET void attend_rows(const uint16_t* q, int64_t row_stride, const Packed& kv,
                                   float scale, int64_t row0, int64_t row1, uint16_t* out,
                                   std::vector<float>& scores, std::vector<uint16_t>& probs) {
  const int64_t keys = kv.keys, pad = kv.keys_pad, d = kv.dim, pairs = d / 2;
  const int64_t blocks = pad / kLanes;
  const int64_t rows = row1 - row0;
  scores.resize(rows * pad);
  probs.resize(rows * pad);
  const __m512 vscale = _mm512_set1_ps(scale);
  // Scores, four query rows by four key blocks at a time: 16 independent accumulators
  // (vdpbf16ps has a latency of several cycles), each K block loaded once for four rows.
  for (int64_t r = 0; r < rows; r += 4) {
    const int64_t nr = std::min<int64_t>(4, rows - r);
    const uint32_t* qr[4];
    for (int64_t i = 0; i < 4; ++i) {
      qr[i] = reinterpret_cast<const uint32_t*>(q + (row0 + r + std::min(i, nr - 1)) * row_stride);
    }
    int64_t jb = 0;
    for (; jb + 4 <= blocks; jb += 4) score_tile<4>(qr, kv, jb, pairs, nr, vscale, scores, r, pad);
    for (; jb < blocks; ++jb) score_tile<1>(qr, kv, jb, pairs, nr, vscale, scores, r, pad);
  }
  // Softmax numerators in bf16 (padded keys 0) and row sums in fp32.
  const __mmask16 tail = static_cast<__mmask16>(
      keys % kLanes == 0 ? 0xFFFF : (1u << (keys % kLanes)) - 1u);
  std::vector<float> sums(rows);
  for (int64_t r = 0; r < rows; ++r) {
    float* s = scores.data() + r * pad;
    __m512 top = _mm512_set1_ps(-INFINITY);
    for (int64_t jb = 0; jb < blocks; ++jb) {
      const __mmask16 m = jb == blocks - 1 ? tail : 0xFFFF;
      top = _mm512_mask_max_ps(top, m, top, _mm512_loadu_ps(s + jb * kLanes));
    }
    const __m512 vtop = _mm512_set1_ps(_mm512_reduce_max_ps(top));
    __m512 total = _mm512_setzero_ps();
    uint16_t* pr = probs.data() + r * pad;
    for (int64_t jb = 0; jb < blocks; ++jb) {
      const __mmask16 m = jb == blocks - 1 ? tail : 0xFFFF;
      __m512 e = exp_nonpositive(_mm512_sub_ps(_mm512_loadu_ps(s + jb * kLanes), vtop));
      e = _mm512_maskz_mov_ps(m, e);
      const __m256bh e16 = _mm512_cvtneps_pbh(e);
      // Sum what the product with V will use: the rounded numerators.
      total = _mm512_add_ps(total, _mm512_cvtpbh_ps(e16));
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(pr + jb * kLanes),
                          reinterpret_cast<__m256i>(e16));
    }
    sums[r] = _mm512_reduce_add_ps(total);
  }
  // Numerators times V, R rows at a time (R * DB accumulators), then divided by the row sums.
  constexpr int64_t R = DB <= 4 ? 4 : 2;
  for (int64_t r = 0; r < rows; r += R) {
    const int64_t nr = std::min<int64_t>(R, rows - r);
    __m512 acc[R][DB];
    const uint32_t* pr[R];
    for (int64_t i = 0; i < R; ++i) {
      for (int64_t db = 0; db < DB; ++db) acc[i][db] = _mm512_setzero_ps();
      pr[i] = reinterpret_cast<const uint32_t*>(probs.data() + (r + std::min(i, nr - 1)) * pad);
    }
    for (int64_t jp = 0; jp < pad / 2; ++jp) {
      const uint32_t* vp = kv.v.data() + jp * d;
      __m512i vv[DB];
      for (int64_t db = 0; db < DB; ++db) vv[db] = _mm512_loadu_si512(vp + db * kLanes);
      for (int64_t i = 0; i < R; ++i) {
        const __m512bh a = as_bh(_mm512_set1_epi32(static_cast<int>(pr[i][jp])));
        for (int64_t db = 0; db < DB; ++db) acc[i][db] = _mm512_dpbf16_ps(acc[i][db], a, as_bh(vv[db]));
      }
    }
    for (int64_t i = 0; i < nr; ++i) {
      const __m512 inv = _mm512_set1_ps(1.0f / sums[r + i]);
      uint16_t* o = out + (row0 + r + i) * row_stride;
      for (int64_t db = 0; db < DB; ++db) {
        const __m256bh o16 = _mm512_cvtneps_pbh(_mm512_mul_ps(acc[i][db], inv));
        _mm256_storeu_si256(reinterpret_cast<__m256i*>(o + db * kLanes),
                            reinterpret_cast<__m256i>(o16));
      }
    }
  }
}

}  // namespace

bool attention_supported() { return __builtin_cpu_supports("avx512bf16"); }

at::Tensor attention_bf16(const at::Tensor& q_in, const at::Tensor& k_in, const at::Tensor& v_in,
                          int64_t heads, double scale) {
  TORCH_CHECK(attention_supported(), "attention_bf16 needs a CPU with AVX-512-BF16");
  for (const at::Tensor* t : {&q_in, &k_in, &v_in}) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == at::kBFloat16 && t->dim() == 3,
                "q, k and v must be bfloat16 (B, L, C) CPU tensors");
  }
  const int64_t b = q_in.size(0), l = q_in.size(1), c = q_in.size(2), s = k_in.size(1);
  TORCH_CHECK(k_in.sizes() == v_in.sizes() && k_in.size(0) == b && k_in.size(2) == c,
              "k and v must be (B, S, C) like q ", q_in.sizes(), ", got ", k_in.sizes(), " and ",
              v_in.sizes());
  TORCH_CHECK(heads > 0 && c % heads == 0, "channels ", c, " do not split into ", heads, " heads");
  const int64_t d = c / heads;
  TORCH_CHECK(d % kLanes == 0 && d <= kMaxHeadDim, "head size ", d,
              " must be a multiple of 16 up to 128");
  TORCH_CHECK(s > 0 || l == 0, "no keys to attend to");
  const at::Tensor q = q_in.contiguous(), k = k_in.contiguous(), v = v_in.contiguous();
  at::Tensor out = at::empty({b, l, c}, q.options());
  if (out.numel() == 0) return out;
  const auto* qp = reinterpret_cast<const uint16_t*>(q.data_ptr());
  const auto* kp = reinterpret_cast<const uint16_t*>(k.data_ptr());
  const auto* vp = reinterpret_cast<const uint16_t*>(v.data_ptr());
  auto* op = reinterpret_cast<uint16_t*>(out.data_ptr());
  std::vector<Packed> packed(b * heads);
  at::parallel_for(0, b * heads, 1, [&](int64_t begin, int64_t end) {
    for (int64_t bh = begin; bh < end; ++bh) {
      const int64_t bi = bh / heads, h = bh % heads;
      Packed& p = packed[bh];
      p.keys = s;
      p.keys_pad = (s + kLanes - 1) / kLanes * kLanes;
      p.dim = d;
      pack(kp + bi * s * c + h * d, vp + bi * s * c + h * d, c, p);
    }
  });
  using Rows = void (*)(const uint16_t*, int64_t, const Packed&, float, int64_t, int64_t,
                       uint16_t*, std::vector<float>&, std::vector<uint16_t>&);
  static constexpr Rows kRows[] = {attend_rows<1>, attend_rows<2>, attend_rows<3>,
                                   attend_rows<4>, attend_rows<5>, attend_rows<6>,
                                   attend_rows<7>, attend_rows<8>};
  const Rows rows = kRows[d / kLanes - 1];
  const int64_t row_blocks = (l + kRowBlock - 1) / kRowBlock;
  const float fscale = static_cast<float>(scale);
  at::parallel_for(0, b * heads * row_blocks, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> scores;
    std::vector<uint16_t> probs;
    for (int64_t task = begin; task < end; ++task) {
      const int64_t bh = task / row_blocks, rb = task % row_blocks;
      const int64_t bi = bh / heads, h = bh % heads;
      const int64_t row0 = rb * kRowBlock, row1 = std::min(l, row0 + kRowBlock);
      rows(qp + bi * l * c + h * d, c, packed[bh], fscale, row0, row1, op + bi * l * c + h * d,
           scores, probs);
    }
  });
  return out;
}

#else  // not x86-64 with GCC: PyTorch's attention runs

bool attention_supported() { return false; }

at::Tensor attention_bf16(const at::Tensor&, const at::Tensor&, const at::Tensor&, int64_t,
                          double) {
  TORCH_CHECK(false, "attention_bf16 is built for x86-64 with GCC only");
}

#endif

}  // namespace maptr
