// Fused CPU kernels of the network's sampling stages (issue #44), the C++ twin of the
// pure-PyTorch paths in maptr_ros/model/attention.py and maptr_ros/model/gkt.py, which stay
// the fallback and the oracle.
//
//   deform_sample: bilinear samples of a channels-last value map at every query's points, and
//       their weighted sum over the points (and queue slots), for all heads in one pass.
//   deform_attend: the same from the attention's raw outputs: the softmax of the weights over
//       each run of points and the sampling locations from reference points and offsets in
//       cells are computed in the pass, and the result is written in the values' dtype.
//   gkt_reference: GKT's kernel gather with its softmax over the taps and the sum over the
//       cameras that see the cell, in one pass (``reference`` sampling).
//   gkt_masked: the same for ``masked`` sampling: the softmax over each camera's valid taps
//       and the mean over the cameras with any, in the pass.
//   gkt_weighted: GKT's gather with precomputed tap weights.
// The fused bf16 self-attention is in attention.cpp; this file defines the module.
//
// Values are float32 or bfloat16, channels innermost: ``(B, S, C)``, head ``h`` owning the
// channels ``[h * D, (h + 1) * D)``. Sampling coordinates and weights are float32 (others are
// converted); every sum is accumulated in float32 and returned in float32 (deform_attend and
// the GKT kernels: in the values' dtype, rounded once at the end). Work is split over (batch, query) rows with
// at::parallel_for (OpenMP, the threads of torch.get_num_threads()). The inner loop over a
// head's D channels is a plain loop the compiler vectorises; on x86-64 it is compiled for
// AVX-512, AVX2 + FMA and baseline SSE2 (target_clones), the CPU picking its clone at load time.
// (at::vec is not used: outside PyTorch's own build it compiles to its generic width, without
// PyTorch's per-CPU dispatch.)

#include <torch/extension.h>

#include "attention.h"

#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

// Bumped whenever an interface changes; the Python loader refuses a build with another value.
constexpr int64_t kKernelVersion = 3;

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define MAPTR_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define MAPTR_CLONES
#endif

inline float load(const float* p, int64_t i) { return p[i]; }

inline float load(const uint16_t* p, int64_t i) {
  uint32_t bits = static_cast<uint32_t>(p[i]) << 16;
  float f;
  std::memcpy(&f, &bits, sizeof(f));
  return f;
}

// acc[0:n] += w * src[0:n]
template <typename T>
inline __attribute__((always_inline)) void axpy(
    float* __restrict acc, const T* __restrict src, float w, int64_t n) {
#pragma omp simd
  for (int64_t i = 0; i < n; ++i) {
    acc[i] += w * load(src, i);
  }
}

// ---- deformable attention --------------------------------------------------------------

struct DeformArgs {
  int64_t queries, heads, points, height, width, channels;
  // Either grid and weights (deform_sample) or reference, offsets and logits (deform_attend).
  const float* grid;       // (B, Q, heads, P, 2) in grid_sample's [-1, 1]
  const float* weights;    // (B, Q, heads, P)
  const float* reference;  // (B, Q, 2) normalised (x, y) in [0, 1] of the map
  const float* offsets;    // (B, Q, heads, P, 2) in map cells
  const float* logits;     // (B, Q, heads, P): softmax over each run of `group` points
  int64_t group;
  float scale;             // times the softmax
  void* out;               // (B, Q, C), float32 or the values' bfloat16
  bool out_bf16;
};

// float -> bfloat16, round to nearest even (NaN stays NaN), as c10::BFloat16 rounds.
inline uint16_t to_bf16(float f) {
  uint32_t bits;
  std::memcpy(&bits, &f, sizeof(bits));
  if (f != f) return 0x7FC0;
  bits += 0x7FFFu + ((bits >> 16) & 1u);
  return static_cast<uint16_t>(bits >> 16);
}

// Rows [begin, end) of the (B * Q) rows; value_b is picked per row.
template <typename T>
inline __attribute__((always_inline)) void deform_rows(
    const DeformArgs& a, const T* value, int64_t begin, int64_t end) {
  const int64_t heads = a.heads, points = a.points, h_in = a.height, w_in = a.width;
  const int64_t c = a.channels, d = c / heads, s = h_in * w_in;
  std::vector<float> scratch(a.out_bf16 ? c : 0), probs(a.logits != nullptr ? points : 0);
  for (int64_t row = begin; row < end; ++row) {
    const int64_t b = row / a.queries;
    const T* value_b = value + b * s * c;
    float* out = a.out_bf16 ? scratch.data() : static_cast<float*>(a.out) + row * c;
    std::fill(out, out + c, 0.0f);
    for (int64_t h = 0; h < heads; ++h) {
      float* acc = out + h * d;
      const T* value_h = value_b + h * d;
      const int64_t first = (row * heads + h) * points;  // this head's point 0
      if (a.logits != nullptr) {  // softmax over each group of points, times scale
        const float* logit = a.logits + first;
        for (int64_t g = 0; g < points; g += a.group) {
          float top = logit[g];
          for (int64_t p = g + 1; p < g + a.group; ++p) top = std::max(top, logit[p]);
          float total = 0.0f;
          for (int64_t p = g; p < g + a.group; ++p) {
            probs[p] = std::exp(logit[p] - top);
            total += probs[p];
          }
          const float norm = a.scale / total;
          for (int64_t p = g; p < g + a.group; ++p) probs[p] *= norm;
        }
      }
      for (int64_t p = 0; p < points; ++p) {
        const int64_t k = first + p;
        float weight, x, y;
        if (a.logits != nullptr) {
          weight = probs[p];
          // The PyTorch path's steps, in its order (location, grid, pixel), so that both
          // round alike: location = reference + offset / size, grid = 2 location - 1.
          const float gx = 2.0f * (a.reference[2 * row] + a.offsets[2 * k] / w_in) - 1.0f;
          const float gy = 2.0f * (a.reference[2 * row + 1] + a.offsets[2 * k + 1] / h_in) - 1.0f;
          x = ((gx + 1.0f) * w_in - 1.0f) / 2.0f;
          y = ((gy + 1.0f) * h_in - 1.0f) / 2.0f;
        } else {
          weight = a.weights[k];
          // grid_sample's unnormalisation with align_corners=False.
          x = ((a.grid[2 * k] + 1.0f) * w_in - 1.0f) / 2.0f;
          y = ((a.grid[2 * k + 1] + 1.0f) * h_in - 1.0f) / 2.0f;
        }
        if (weight == 0.0f || !(x > -1.0f && x < w_in && y > -1.0f && y < h_in)) {
          continue;  // no corner inside the map (or NaN): zero padding adds nothing
        }
        const float x0f = std::floor(x), y0f = std::floor(y);
        const int64_t x0 = static_cast<int64_t>(x0f), y0 = static_cast<int64_t>(y0f);
        const float fx = x - x0f, fy = y - y0f;
        const float cw[4] = {(1.0f - fx) * (1.0f - fy), fx * (1.0f - fy), (1.0f - fx) * fy,
                             fx * fy};
        const int64_t cx[4] = {x0, x0 + 1, x0, x0 + 1};
        const int64_t cy[4] = {y0, y0, y0 + 1, y0 + 1};
        for (int corner = 0; corner < 4; ++corner) {
          const int64_t xx = cx[corner], yy = cy[corner];
          if (xx < 0 || xx >= w_in || yy < 0 || yy >= h_in) continue;
          axpy(acc, value_h + (yy * w_in + xx) * c, weight * cw[corner], d);
        }
      }
    }
    if (a.out_bf16) {
      uint16_t* dst = static_cast<uint16_t*>(a.out) + row * c;
      for (int64_t i = 0; i < c; ++i) dst[i] = to_bf16(out[i]);
    }
  }
}

MAPTR_CLONES void deform_rows_f32(const DeformArgs& a, const float* v, int64_t b, int64_t e) {
  deform_rows(a, v, b, e);
}

MAPTR_CLONES void deform_rows_bf16(const DeformArgs& a, const uint16_t* v, int64_t b, int64_t e) {
  deform_rows(a, v, b, e);
}

void check_value(const at::Tensor& value) {
  TORCH_CHECK(value.device().is_cpu(), "value must be on the CPU");
  TORCH_CHECK(value.dim() == 3, "value must be (B, S, C), got ", value.sizes());
  TORCH_CHECK(value.scalar_type() == at::kFloat || value.scalar_type() == at::kBFloat16,
              "value must be float32 or bfloat16, got ", value.scalar_type());
}

void check_deform(const at::Tensor& value, int64_t height, int64_t width,
                  const at::Tensor& points, const at::Tensor& weights, const char* what) {
  check_value(value);
  TORCH_CHECK(points.dim() == 5 && points.size(4) == 2, what, " must be (B, Q, heads, P, 2), got ",
              points.sizes());
  TORCH_CHECK(value.size(0) == points.size(0) && value.size(1) == height * width, "value ",
              value.sizes(), " does not match B = ", points.size(0), " and H * W = ",
              height * width);
  TORCH_CHECK(value.size(2) % points.size(2) == 0, "channels ", value.size(2),
              " do not split into ", points.size(2), " heads");
  TORCH_CHECK(weights.sizes() == points.sizes().slice(0, 4),
              "weights must be (B, Q, heads, P), got ", weights.sizes());
}

at::Tensor deform_run(const at::Tensor& value_in, DeformArgs args, int64_t b) {
  const at::Tensor value = value_in.contiguous();
  const bool bf16 = value.scalar_type() == at::kBFloat16;
  at::Tensor out = at::empty({b, args.queries, args.channels},
                             value.options().dtype(args.out_bf16 ? at::kBFloat16 : at::kFloat));
  if (out.numel() == 0) return out;
  args.out = out.data_ptr();
  const void* v = value.data_ptr();
  at::parallel_for(0, b * args.queries, 16, [&](int64_t begin, int64_t end) {
    if (bf16) {
      deform_rows_bf16(args, static_cast<const uint16_t*>(v), begin, end);
    } else {
      deform_rows_f32(args, static_cast<const float*>(v), begin, end);
    }
  });
  return out;
}

at::Tensor deform_sample(const at::Tensor& value, int64_t height, int64_t width,
                         const at::Tensor& grid_in, const at::Tensor& weights_in) {
  check_deform(value, height, width, grid_in, weights_in, "grid");
  const at::Tensor grid = grid_in.to(at::kFloat).contiguous();
  const at::Tensor weights = weights_in.to(at::kFloat).contiguous();
  DeformArgs args{grid.size(1), grid.size(2), grid.size(3), height, width, value.size(2),
                  grid.data_ptr<float>(), weights.data_ptr<float>(), nullptr, nullptr, nullptr,
                  0, 1.0f, nullptr, false};
  return deform_run(value, args, grid.size(0));
}

at::Tensor deform_attend(const at::Tensor& value, int64_t height, int64_t width,
                         const at::Tensor& reference_in, const at::Tensor& offsets_in,
                         const at::Tensor& logits_in, int64_t group, double scale) {
  check_deform(value, height, width, offsets_in, logits_in, "offsets");
  const int64_t b = offsets_in.size(0), q = offsets_in.size(1), points = offsets_in.size(3);
  TORCH_CHECK(reference_in.dim() == 3 && reference_in.size(0) == b &&
                  reference_in.size(1) == q && reference_in.size(2) == 2,
              "reference must be (B, Q, 2), got ", reference_in.sizes());
  TORCH_CHECK(group > 0 && points % group == 0, "points ", points, " do not split into groups of ",
              group);
  const at::Tensor reference = reference_in.to(at::kFloat).contiguous();
  const at::Tensor offsets = offsets_in.to(at::kFloat).contiguous();
  const at::Tensor logits = logits_in.to(at::kFloat).contiguous();
  DeformArgs args{q, offsets.size(2), points, height, width, value.size(2), nullptr, nullptr,
                  reference.data_ptr<float>(), offsets.data_ptr<float>(),
                  logits.data_ptr<float>(), group, static_cast<float>(scale), nullptr,
                  value.scalar_type() == at::kBFloat16};
  return deform_run(value, args, b);
}

// ---- GKT gather ------------------------------------------------------------------------

struct GktArgs {
  int64_t cells, heads, cameras, taps, sources, channels;
  const int64_t* index;      // (B, heads, cells, N_cam, taps) into the S value rows
  const float* logits;       // reference and masked: (B, cells, heads * taps); else nullptr
  const float* cam_scale;    // reference: (B, cells, N_cam); else nullptr
  const uint8_t* valid;      // masked: (B, heads, cells, N_cam, taps); else nullptr
  const float* weights;      // weighted: (B, heads, cells, N_cam, taps); else nullptr
  void* out;                 // (B, cells, C), float32 or the values' bfloat16
  bool out_bf16;
};

template <typename T>
inline __attribute__((always_inline)) void gkt_rows(
    const GktArgs& a, const T* value, int64_t begin, int64_t end) {
  const int64_t heads = a.heads, cams = a.cameras, taps = a.taps, c = a.channels;
  const int64_t d = c / heads, per_head = cams * taps;
  std::vector<float> probs(taps), cam_norm(cams), scratch(a.out_bf16 ? c : 0);
  for (int64_t row = begin; row < end; ++row) {
    const int64_t b = row / a.cells, cell = row % a.cells;
    const T* value_b = value + b * a.sources * c;
    float* out = a.out_bf16 ? scratch.data() : static_cast<float*>(a.out) + row * c;
    std::fill(out, out + c, 0.0f);
    for (int64_t h = 0; h < heads; ++h) {
      const int64_t base = ((b * heads + h) * a.cells + cell) * per_head;
      const int64_t* index = a.index + base;
      if (a.logits != nullptr) {  // exponentials of the kernel's taps, from their maximum
        const float* logit = a.logits + row * heads * taps + h * taps;
        float top = logit[0];
        for (int64_t t = 1; t < taps; ++t) top = std::max(top, logit[t]);
        float total = 0.0f;
        for (int64_t t = 0; t < taps; ++t) {
          probs[t] = std::exp(logit[t] - top);
          total += probs[t];
        }
        if (a.valid == nullptr) {  // reference: softmax over all taps
          for (int64_t t = 0; t < taps; ++t) probs[t] /= total;
        }
      }
      if (a.valid != nullptr) {  // masked: softmax over each camera's valid taps, mean over
        int64_t seen = 0;        // the cameras with any
        for (int64_t n = 0; n < cams; ++n) {
          float total = 0.0f;
          bool any = false;
          for (int64_t t = 0; t < taps; ++t) {
            if (a.valid[base + n * taps + t]) {
              total += probs[t];
              any = true;
            }
          }
          cam_norm[n] = any ? std::max(total, 1e-30f) : 0.0f;
          seen += any ? 1 : 0;
        }
        for (int64_t n = 0; n < cams; ++n) {
          if (cam_norm[n] != 0.0f) cam_norm[n] = 1.0f / (cam_norm[n] * std::max<int64_t>(seen, 1));
        }
      }
      float* acc = out + h * d;
      const T* value_h = value_b + h * d;
      for (int64_t n = 0; n < cams; ++n) {
        float scale = 1.0f;
        if (a.cam_scale != nullptr) scale = a.cam_scale[row * cams + n];
        if (a.valid != nullptr) scale = cam_norm[n];
        if (scale == 0.0f) continue;  // the camera does not see the cell
        for (int64_t t = 0; t < taps; ++t) {
          const int64_t k = n * taps + t;
          float w;
          if (a.weights != nullptr) {
            w = a.weights[base + k];
          } else if (a.valid != nullptr) {
            w = a.valid[base + k] ? probs[t] * scale : 0.0f;
          } else {
            w = scale * probs[t];
          }
          if (w == 0.0f) continue;
          const int64_t src = index[k];
          TORCH_CHECK(src >= 0 && src < a.sources, "GKT tap index ", src, " outside [0, ",
                      a.sources, ")");
          axpy(acc, value_h + src * c, w, d);
        }
      }
    }
    if (a.out_bf16) {
      uint16_t* dst = static_cast<uint16_t*>(a.out) + row * c;
      for (int64_t i = 0; i < c; ++i) dst[i] = to_bf16(out[i]);
    }
  }
}

MAPTR_CLONES void gkt_rows_f32(const GktArgs& a, const float* v, int64_t b, int64_t e) {
  gkt_rows(a, v, b, e);
}

MAPTR_CLONES void gkt_rows_bf16(const GktArgs& a, const uint16_t* v, int64_t b, int64_t e) {
  gkt_rows(a, v, b, e);
}

at::Tensor gkt_run(const at::Tensor& value_in, const at::Tensor& index_in, GktArgs args) {
  const int64_t b = value_in.size(0);
  const at::Tensor value = value_in.contiguous();
  const at::Tensor index = index_in.to(at::kLong).contiguous();
  const bool bf16 = value.scalar_type() == at::kBFloat16;
  args.out_bf16 = bf16;
  at::Tensor out = at::empty({b, args.cells, args.channels}, value.options());
  if (out.numel() == 0) return out;
  args.index = index.data_ptr<int64_t>();
  args.out = out.data_ptr();
  const void* v = value.data_ptr();
  at::parallel_for(0, b * args.cells, 16, [&](int64_t begin, int64_t end) {
    if (bf16) {
      gkt_rows_bf16(args, static_cast<const uint16_t*>(v), begin, end);
    } else {
      gkt_rows_f32(args, static_cast<const float*>(v), begin, end);
    }
  });
  return out;
}

void check_index(const at::Tensor& value, const at::Tensor& index) {
  check_value(value);
  TORCH_CHECK(index.dim() == 5, "index must be (B, heads, cells, N_cam, taps), got ",
              index.sizes());
  TORCH_CHECK(index.size(0) == value.size(0), "index and value disagree on B");
  TORCH_CHECK(value.size(2) % index.size(1) == 0, "channels ", value.size(2),
              " do not split into ", index.size(1), " heads");
}

void check_logits(const at::Tensor& index, const at::Tensor& logits) {
  const int64_t b = index.size(0), heads = index.size(1), cells = index.size(2),
                taps = index.size(4);
  TORCH_CHECK(logits.dim() == 3 && logits.size(0) == b && logits.size(1) == cells &&
                  logits.size(2) == heads * taps,
              "logits must be (B, cells, heads * taps), got ", logits.sizes());
}

at::Tensor gkt_reference(const at::Tensor& value, const at::Tensor& index,
                         const at::Tensor& logits_in, const at::Tensor& cam_scale_in) {
  check_index(value, index);
  check_logits(index, logits_in);
  const int64_t b = index.size(0), cells = index.size(2), cams = index.size(3);
  TORCH_CHECK(cam_scale_in.dim() == 3 && cam_scale_in.size(0) == b &&
                  cam_scale_in.size(1) == cells && cam_scale_in.size(2) == cams,
              "cam_scale must be (B, cells, N_cam), got ", cam_scale_in.sizes());
  const at::Tensor logits = logits_in.to(at::kFloat).contiguous();
  const at::Tensor cam_scale = cam_scale_in.to(at::kFloat).contiguous();
  const GktArgs args{cells,          index.size(1),           cams,    index.size(4),
                     value.size(1),  value.size(2),           nullptr, logits.data_ptr<float>(),
                     cam_scale.data_ptr<float>(), nullptr, nullptr, nullptr, false};
  return gkt_run(value, index, args);
}

at::Tensor gkt_masked(const at::Tensor& value, const at::Tensor& index,
                      const at::Tensor& valid_in, const at::Tensor& logits_in) {
  check_index(value, index);
  check_logits(index, logits_in);
  TORCH_CHECK(valid_in.sizes() == index.sizes(), "valid must match index ", index.sizes(),
              ", got ", valid_in.sizes());
  const at::Tensor logits = logits_in.to(at::kFloat).contiguous();
  const at::Tensor valid = valid_in.to(at::kByte).contiguous();
  const GktArgs args{index.size(2), index.size(1), index.size(3), index.size(4),
                     value.size(1), value.size(2), nullptr,       logits.data_ptr<float>(),
                     nullptr,       valid.data_ptr<uint8_t>(),    nullptr, nullptr, false};
  return gkt_run(value, index, args);
}

at::Tensor gkt_weighted(const at::Tensor& value, const at::Tensor& index,
                        const at::Tensor& weights_in) {
  check_index(value, index);
  TORCH_CHECK(weights_in.sizes() == index.sizes(), "weights must match index ",
              index.sizes(), ", got ", weights_in.sizes());
  const at::Tensor weights = weights_in.to(at::kFloat).contiguous();
  const GktArgs args{index.size(2), index.size(1), index.size(3), index.size(4),
                     value.size(1), value.size(2), nullptr,       nullptr,
                     nullptr,       nullptr,       weights.data_ptr<float>(), nullptr, false};
  return gkt_run(value, index, args);
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "Fused CPU kernels of maptr_ros's sampling stages (deformable attention, GKT).";
  m.attr("KERNEL_VERSION") = kKernelVersion;
  m.def("deform_sample", &deform_sample,
        "value (B, H*W, C) f32|bf16, H, W, grid (B, Q, heads, P, 2) in [-1, 1], "
        "weights (B, Q, heads, P) -> (B, Q, C) float32",
        py::arg("value"), py::arg("height"), py::arg("width"), py::arg("grid"),
        py::arg("weights"));
  m.def("deform_attend", &deform_attend,
        "value (B, H*W, C) f32|bf16, H, W, reference (B, Q, 2) in [0, 1], offsets "
        "(B, Q, heads, P, 2) in cells, logits (B, Q, heads, P) (softmax over each run of "
        "group points, times scale) -> (B, Q, C) in value's dtype",
        py::arg("value"), py::arg("height"), py::arg("width"), py::arg("reference"),
        py::arg("offsets"), py::arg("logits"), py::arg("group"), py::arg("scale"));
  m.def("gkt_reference", &gkt_reference,
        "value (B, S, C) f32|bf16, index (B, heads, cells, N_cam, taps), logits "
        "(B, cells, heads * taps), cam_scale (B, cells, N_cam) -> (B, cells, C) in value's dtype",
        py::arg("value"), py::arg("index"), py::arg("logits"), py::arg("cam_scale"));
  m.def("gkt_masked", &gkt_masked,
        "value (B, S, C) f32|bf16, index and valid (B, heads, cells, N_cam, taps), logits "
        "(B, cells, heads * taps) -> (B, cells, C) in value's dtype",
        py::arg("value"), py::arg("index"), py::arg("valid"), py::arg("logits"));
  m.def("gkt_weighted", &gkt_weighted,
        "value (B, S, C) f32|bf16, index and weights (B, heads, cells, N_cam, taps) "
        "-> (B, cells, C) in value's dtype",
        py::arg("value"), py::arg("index"), py::arg("weights"));
  m.def("attention_supported", &maptr::attention_supported,
        "whether this CPU runs attention_bf16 (AVX-512-BF16)");
  m.def("attention_bf16", &maptr::attention_bf16,
        "softmax(q k^T * scale) v per head, no mask: q (B, L, C), k and v (B, S, C) bfloat16, "
        "C / heads a multiple of 16 up to 128 -> (B, L, C) bfloat16",
        py::arg("q"), py::arg("k"), py::arg("v"), py::arg("heads"), py::arg("scale"));
}
