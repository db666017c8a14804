// Fused bf16 self-attention (attention.cpp), registered by sampling.cpp's module.
#pragma once

#include <torch/extension.h>

namespace maptr {

// Whether this CPU runs attention_bf16 (AVX-512-BF16).
bool attention_supported();

// softmax(q k^T * scale) v per head, no mask: q (B, L, C), k and v (B, S, C) bfloat16, head h
// on channels [h * C / heads, (h + 1) * C / heads), C / heads a multiple of 16 up to 128
// -> (B, L, C) bfloat16.
at::Tensor attention_bf16(const at::Tensor& q, const at::Tensor& k, const at::Tensor& v,
                          int64_t heads, double scale);

}  // namespace maptr
