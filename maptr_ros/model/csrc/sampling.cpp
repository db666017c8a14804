// Fused CPU kernels of the network's sampling stages (issue #44), the C++ twin of the
// pure-PyTorch paths in maptr_ros/model/attention.py and maptr_ros/model/gkt.py, which stay
// the fallback and the oracle.
//
//   deform_sample: bilinear samples of a channels-last value map at every query's points, and
//       their weighted sum over the points (and queue slots), for all heads in one pass.
//   gkt_reference: GKT's kernel gather with its softmax over the taps and the sum over the
//       cameras that see the cell, in one pass (``reference`` sampling).
//   gkt_weighted: GKT's gather with precomputed tap weights (``masked`` sampling).
//
// Values are float32 or bfloat16, channels innermost: ``(B, S, C)``, head ``h`` owning the
// channels ``[h * D, (h + 1) * D)``. Sampling coordinates and weights are float32; every sum is
// accumulated in float32 and returned in float32. Work is split over (batch, query) rows with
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
constexpr int64_t kKernelVersion = 2;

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
  const float* grid;     // (B, Q, heads, P, 2) in grid_sample's [-1, 1]
  const float* weights;  // (B, Q, heads, P)
  float* out;            // (B, Q, C)
};

// Rows [begin, end) of the (B * Q) rows; value_b is picked per row.
template <typename T>
inline __attribute__((always_inline)) void deform_rows(
    const DeformArgs& a, const T* value, int64_t begin, int64_t end) {
  const int64_t heads = a.heads, points = a.points, h_in = a.height, w_in = a.width;
  const int64_t c = a.channels, d = c / heads, s = h_in * w_in;
  for (int64_t row = begin; row < end; ++row) {
    const int64_t b = row / a.queries;
    const T* value_b = value + b * s * c;
    float* out = a.out + row * c;
    std::fill(out, out + c, 0.0f);
    const float* grid = a.grid + row * heads * points * 2;
    const float* weights = a.weights + row * heads * points;
    for (int64_t h = 0; h < heads; ++h) {
      float* acc = out + h * d;
      const T* value_h = value_b + h * d;
      for (int64_t p = 0; p < points; ++p) {
        const int64_t k = h * points + p;
        const float weight = weights[k];
        // grid_sample's unnormalisation with align_corners=False, then bilinear corners.
        const float x = ((grid[2 * k] + 1.0f) * w_in - 1.0f) / 2.0f;
        const float y = ((grid[2 * k + 1] + 1.0f) * h_in - 1.0f) / 2.0f;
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

at::Tensor deform_sample(const at::Tensor& value_in, int64_t height, int64_t width,
                         const at::Tensor& grid_in, const at::Tensor& weights_in) {
  check_value(value_in);
  TORCH_CHECK(grid_in.dim() == 5 && grid_in.size(4) == 2,
              "grid must be (B, Q, heads, P, 2), got ", grid_in.sizes());
  const int64_t b = grid_in.size(0), q = grid_in.size(1), heads = grid_in.size(2),
                points = grid_in.size(3), c = value_in.size(2);
  TORCH_CHECK(value_in.size(0) == b && value_in.size(1) == height * width,
              "value ", value_in.sizes(), " does not match B = ", b, " and H * W = ",
              height * width);
  TORCH_CHECK(c % heads == 0, "channels ", c, " do not split into ", heads, " heads");
  TORCH_CHECK(weights_in.sizes() == grid_in.sizes().slice(0, 4),
              "weights must be (B, Q, heads, P), got ", weights_in.sizes());
  const at::Tensor value = value_in.contiguous();
  const at::Tensor grid = grid_in.to(at::kFloat).contiguous();
  const at::Tensor weights = weights_in.to(at::kFloat).contiguous();
  at::Tensor out = at::empty({b, q, c}, value.options().dtype(at::kFloat));
  if (out.numel() == 0) return out;
  const DeformArgs args{q, heads, points, height, width, c, grid.data_ptr<float>(),
                        weights.data_ptr<float>(), out.data_ptr<float>()};
  const bool bf16 = value.scalar_type() == at::kBFloat16;
  const void* v = value.data_ptr();
  at::parallel_for(0, b * q, 16, [&](int64_t begin, int64_t end) {
    if (bf16) {
      deform_rows_bf16(args, static_cast<const uint16_t*>(v), begin, end);
    } else {
      deform_rows_f32(args, static_cast<const float*>(v), begin, end);
    }
  });
  return out;
}

// ---- GKT gather ------------------------------------------------------------------------

struct GktArgs {
  int64_t cells, heads, cameras, taps, sources, channels;
  const int64_t* index;      // (B, heads, cells, N_cam, taps) into the S value rows
  const float* logits;       // reference: (B, cells, heads * taps); else nullptr
  const float* cam_scale;    // reference: (B, cells, N_cam); else nullptr
  const float* weights;      // weighted: (B, heads, cells, N_cam, taps); else nullptr
  float* out;                // (B, cells, C)
};

template <typename T>
inline __attribute__((always_inline)) void gkt_rows(
    const GktArgs& a, const T* value, int64_t begin, int64_t end) {
  const int64_t heads = a.heads, cams = a.cameras, taps = a.taps, c = a.channels;
  const int64_t d = c / heads, per_head = cams * taps;
  std::vector<float> probs(taps);
  for (int64_t row = begin; row < end; ++row) {
    const int64_t b = row / a.cells, cell = row % a.cells;
    const T* value_b = value + b * a.sources * c;
    float* out = a.out + row * c;
    std::fill(out, out + c, 0.0f);
    for (int64_t h = 0; h < heads; ++h) {
      const int64_t base = ((b * heads + h) * a.cells + cell) * per_head;
      const int64_t* index = a.index + base;
      if (a.logits != nullptr) {  // softmax over the kernel's taps
        const float* logit = a.logits + row * heads * taps + h * taps;
        float top = logit[0];
        for (int64_t t = 1; t < taps; ++t) top = std::max(top, logit[t]);
        float total = 0.0f;
        for (int64_t t = 0; t < taps; ++t) {
          probs[t] = std::exp(logit[t] - top);
          total += probs[t];
        }
        for (int64_t t = 0; t < taps; ++t) probs[t] /= total;
      }
      float* acc = out + h * d;
      const T* value_h = value_b + h * d;
      for (int64_t n = 0; n < cams; ++n) {
        const float scale = a.cam_scale != nullptr ? a.cam_scale[row * cams + n] : 1.0f;
        if (scale == 0.0f) continue;  // the camera does not see the cell
        for (int64_t t = 0; t < taps; ++t) {
          const int64_t k = n * taps + t;
          const float w = a.weights != nullptr ? a.weights[base + k] : scale * probs[t];
          if (w == 0.0f) continue;
          const int64_t src = index[k];
          TORCH_CHECK(src >= 0 && src < a.sources, "GKT tap index ", src, " outside [0, ",
                      a.sources, ")");
          axpy(acc, value_h + src * c, w, d);
        }
      }
    }
  }
}

MAPTR_CLONES void gkt_rows_f32(const GktArgs& a, const float* v, int64_t b, int64_t e) {
  gkt_rows(a, v, b, e);
}

MAPTR_CLONES void gkt_rows_bf16(const GktArgs& a, const uint16_t* v, int64_t b, int64_t e) {
  gkt_rows(a, v, b, e);
}

at::Tensor gkt_run(const at::Tensor& value_in, const at::Tensor& index_in, GktArgs args,
                   const at::Tensor& keep_alive) {
  (void)keep_alive;
  const int64_t b = value_in.size(0);
  const at::Tensor value = value_in.contiguous();
  const at::Tensor index = index_in.to(at::kLong).contiguous();
  at::Tensor out = at::empty({b, args.cells, args.channels}, value.options().dtype(at::kFloat));
  if (out.numel() == 0) return out;
  args.index = index.data_ptr<int64_t>();
  args.out = out.data_ptr<float>();
  const bool bf16 = value.scalar_type() == at::kBFloat16;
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

at::Tensor gkt_reference(const at::Tensor& value, const at::Tensor& index,
                         const at::Tensor& logits_in, const at::Tensor& cam_scale_in) {
  check_index(value, index);
  const int64_t b = index.size(0), heads = index.size(1), cells = index.size(2),
                cams = index.size(3), taps = index.size(4);
  TORCH_CHECK(logits_in.dim() == 3 && logits_in.size(0) == b && logits_in.size(1) == cells &&
                  logits_in.size(2) == heads * taps,
              "logits must be (B, cells, heads * taps), got ", logits_in.sizes());
  TORCH_CHECK(cam_scale_in.dim() == 3 && cam_scale_in.size(0) == b &&
                  cam_scale_in.size(1) == cells && cam_scale_in.size(2) == cams,
              "cam_scale must be (B, cells, N_cam), got ", cam_scale_in.sizes());
  const at::Tensor logits = logits_in.to(at::kFloat).contiguous();
  const at::Tensor cam_scale = cam_scale_in.to(at::kFloat).contiguous();
  const GktArgs args{cells, heads, cams, taps, value.size(1), value.size(2), nullptr,
                     logits.data_ptr<float>(), cam_scale.data_ptr<float>(), nullptr, nullptr};
  return gkt_run(value, index, args, logits);
}

at::Tensor gkt_weighted(const at::Tensor& value, const at::Tensor& index,
                        const at::Tensor& weights_in) {
  check_index(value, index);
  TORCH_CHECK(weights_in.sizes() == index.sizes(), "weights must match index ",
              index.sizes(), ", got ", weights_in.sizes());
  const at::Tensor weights = weights_in.to(at::kFloat).contiguous();
  const GktArgs args{index.size(2), index.size(1), index.size(3), index.size(4),
                     value.size(1), value.size(2), nullptr, nullptr, nullptr,
                     weights.data_ptr<float>(), nullptr};
  return gkt_run(value, index, args, weights);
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
  m.def("gkt_reference", &gkt_reference,
        "value (B, S, C) f32|bf16, index (B, heads, cells, N_cam, taps), logits "
        "(B, cells, heads * taps), cam_scale (B, cells, N_cam) -> (B, cells, C) float32",
        py::arg("value"), py::arg("index"), py::arg("logits"), py::arg("cam_scale"));
  m.def("gkt_weighted", &gkt_weighted,
        "value (B, S, C) f32|bf16, index and weights (B, heads, cells, N_cam, taps) "
        "-> (B, cells, C) float32",
        py::arg("value"), py::arg("index"), py::arg("weights"));
  m.def("attention_supported", &maptr::attention_supported,
        "whether this CPU runs attention_bf16 (AVX-512-BF16)");
  m.def("attention_bf16", &maptr::attention_bf16,
        "softmax(q k^T * scale) v per head, no mask: q (B, L, C), k and v (B, S, C) bfloat16, "
        "C / heads a multiple of 16 up to 128 -> (B, L, C) bfloat16",
        py::arg("q"), py::arg("k"), py::arg("v"), py::arg("heads"), py::arg("scale"));
}
