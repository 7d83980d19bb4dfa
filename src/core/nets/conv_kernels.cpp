#include "rcvc_depth/core/nets/conv_kernels.h"

#include <ATen/core/dispatch/Dispatcher.h>

#include "rcvc_depth/core/switches.h"

#ifdef RCVC_HAVE_DNNL
#include <dnnl.hpp>
#endif

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <mutex>
#include <string>
#include <tuple>
#include <unordered_map>

namespace rcvc_depth {
namespace core {

namespace {

struct PackOps {
  bool available = false;
  c10::optional<c10::OperatorHandle> prepack, run;
};

const PackOps& pack_ops() {
  static const PackOps o = [] {
    PackOps r;
    r.prepack = c10::Dispatcher::singleton().findSchema({"mkldnn_prepacked::conv2d_prepack", ""});
    r.run = c10::Dispatcher::singleton().findSchema({"mkldnn_prepacked::conv2d_run", ""});
    r.available = r.prepack.has_value() && r.run.has_value();
    return r;
  }();
  return o;
}

c10::IValue make_pack(const torch::Tensor& weight, const torch::Tensor& bias, int64_t stride,
                      int64_t padding, const std::array<int64_t, 4>& size, bool relu) {
  torch::jit::Stack st;
  st.emplace_back(weight);
  st.emplace_back(bias.defined() ? c10::IValue(bias) : c10::IValue());
  st.emplace_back(std::vector<int64_t>{stride, stride});
  st.emplace_back(std::vector<int64_t>{padding, padding});
  st.emplace_back(std::vector<int64_t>{1, 1});
  st.emplace_back(static_cast<int64_t>(1));
  st.emplace_back(std::vector<int64_t>(size.begin(), size.end()));
  st.emplace_back(std::string(relu ? "relu" : "none"));
  pack_ops().prepack->callBoxed(&st);
  return st.at(0);
}

torch::Tensor run_pack(const torch::Tensor& x, const c10::IValue& pack) {
  torch::jit::Stack st{x, pack};
  pack_ops().run->callBoxed(&st);
  return st.at(0).toTensor();
}

// The best of two timed runs after an untimed one, in seconds.
template <class F>
double best_time(F&& f) {
  f();
  double best = 1e30;
  for (int i = 0; i < 2; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    best = std::min(best,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

// The other kernel: one oneDNN call (inference_conv2d; run() has checked that it goes to
// oneDNN), then the ReLU.
torch::Tensor run_unpacked(const torch::Tensor& x, const torch::Tensor& weight,
                           const torch::Tensor& bias, int64_t stride, int64_t padding, bool relu) {
  torch::Tensor y = inference_conv2d(x, weight, bias, stride, padding);
  return relu ? y.relu_() : y;
}

#ifdef RCVC_HAVE_DNNL
// oneDNN's Winograd convolution for one layer shape and input size: the primitive (ReLU as a
// post-op when fused), its weights reordered once into the primitive's layout, and the
// reorders between our channels-last tensors and the primitive's blocked activations.
struct Winograd {
  dnnl::convolution_forward conv;
  dnnl::memory::desc src_nhwc, src, dst, dst_nhwc, scratch;
  dnnl::memory weights;
  torch::Tensor bias;  // kept alive: the memory below points into it
  dnnl::memory bias_mem;
  bool has_bias = false;
  std::array<int64_t, 4> out_size{};
};

const dnnl::engine& cpu_engine() {
  static const dnnl::engine e(dnnl::engine::kind::cpu, 0);
  return e;
}

dnnl::memory::desc nhwc_desc(const std::array<int64_t, 4>& s) {
  return dnnl::memory::desc({s[0], s[1], s[2], s[3]}, dnnl::memory::data_type::f32,
                            dnnl::memory::format_tag::nhwc);
}

// The primitive descriptor, or none where oneDNN has no Winograd implementation for it.
c10::optional<dnnl::convolution_forward::primitive_desc> winograd_pd(
    const std::array<int64_t, 4>& w, const std::array<int64_t, 4>& size, int64_t stride,
    int64_t padding, bool bias, bool relu, std::array<int64_t, 4>* out_size) {
  using dnnl::memory;
  if (w[2] != 3 || w[3] != 3 || stride != 1 || w[1] != size[1]) return c10::nullopt;
  const std::array<int64_t, 4> o{size[0], w[0], size[2] + 2 * padding - 2,
                                 size[3] + 2 * padding - 2};
  if (o[2] < 1 || o[3] < 1) return c10::nullopt;
  const auto any = memory::format_tag::any;
  const auto f32 = memory::data_type::f32;
  const memory::desc src({size[0], size[1], size[2], size[3]}, f32, any);
  const memory::desc wt({w[0], w[1], 3, 3}, f32, any);
  const memory::desc dst({o[0], o[1], o[2], o[3]}, f32, any);
  try {
    const auto d =
        bias ? dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference,
                                               dnnl::algorithm::convolution_winograd, src, wt,
                                               memory::desc({w[0]}, f32, memory::format_tag::a),
                                               dst, {1, 1}, {padding, padding}, {padding, padding})
             : dnnl::convolution_forward::desc(dnnl::prop_kind::forward_inference,
                                               dnnl::algorithm::convolution_winograd, src, wt, dst,
                                               {1, 1}, {padding, padding}, {padding, padding});
    dnnl::primitive_attr attr;
    attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
    if (relu) {
      dnnl::post_ops po;
      po.append_eltwise(1.f, dnnl::algorithm::eltwise_relu, 0.f, 0.f);
      attr.set_post_ops(po);
    }
    if (out_size) *out_size = o;
    return dnnl::convolution_forward::primitive_desc(d, attr, cpu_engine());
  } catch (const dnnl::error&) {
    return c10::nullopt;  // not implemented here (oneDNN 2.6: AVX-512 CPUs only)
  }
}

std::shared_ptr<void> make_winograd(const torch::Tensor& weight, const torch::Tensor& bias,
                                    int64_t stride, int64_t padding,
                                    const std::array<int64_t, 4>& size, bool relu) {
  const std::array<int64_t, 4> w{weight.size(0), weight.size(1), weight.size(2), weight.size(3)};
  auto r = std::make_shared<Winograd>();
  const auto pd = winograd_pd(w, size, stride, padding, bias.defined(), relu, &r->out_size);
  if (!pd) return nullptr;
  r->conv = dnnl::convolution_forward(*pd);
  r->src_nhwc = nhwc_desc(size);
  r->src = pd->src_desc();
  r->dst = pd->dst_desc();
  r->dst_nhwc = nhwc_desc(r->out_size);
  r->scratch = pd->scratchpad_desc();
  // The weight in OIHW order (oneDNN reorders into its Winograd layout from plain OIHW only,
  // not from channels-last), reordered once.
  const torch::Tensor wt = weight.detach().contiguous();
  const dnnl::memory::desc user_w({w[0], w[1], w[2], w[3]}, dnnl::memory::data_type::f32,
                                  dnnl::memory::format_tag::oihw);
  dnnl::memory user(user_w, cpu_engine(), wt.data_ptr());
  r->weights = dnnl::memory(pd->weights_desc(), cpu_engine());
  dnnl::stream strm(cpu_engine());
  dnnl::reorder(user, r->weights).execute(strm, user, r->weights);
  strm.wait();
  if (bias.defined()) {
    r->bias = bias.detach().contiguous().clone();
    r->bias_mem = dnnl::memory(pd->bias_desc(), cpu_engine(), r->bias.data_ptr());
    r->has_bias = true;
  }
  return r;
}

// x: a channels-last (or any dense) float tensor of the primitive's input size.
torch::Tensor run_winograd(const torch::Tensor& x_in, const std::shared_ptr<void>& h) {
  const auto& r = *static_cast<const Winograd*>(h.get());
  const torch::Tensor x = x_in.contiguous(torch::MemoryFormat::ChannelsLast);
  const auto& o = r.out_size;
  torch::Tensor y = torch::empty({o[0], o[1], o[2], o[3]},
                                 x.options().memory_format(torch::MemoryFormat::ChannelsLast));
  auto buffer = [&](const dnnl::memory::desc& d) {
    return torch::empty({static_cast<int64_t>(d.get_size())}, x.options().dtype(torch::kByte));
  };
  const auto& eng = cpu_engine();
  thread_local dnnl::stream strm(eng);
  dnnl::memory user_src(r.src_nhwc, eng, x.data_ptr());
  dnnl::memory user_dst(r.dst_nhwc, eng, y.data_ptr());
  torch::Tensor src_buf, dst_buf;
  dnnl::memory src = user_src, dst = user_dst;
  if (r.src != r.src_nhwc) {
    src_buf = buffer(r.src);
    src = dnnl::memory(r.src, eng, src_buf.data_ptr());
    dnnl::reorder(user_src, src).execute(strm, user_src, src);
  }
  if (r.dst != r.dst_nhwc) {
    dst_buf = buffer(r.dst);
    dst = dnnl::memory(r.dst, eng, dst_buf.data_ptr());
  }
  std::unordered_map<int, dnnl::memory> args{
      {DNNL_ARG_SRC, src}, {DNNL_ARG_WEIGHTS, r.weights}, {DNNL_ARG_DST, dst}};
  if (r.has_bias) args.emplace(DNNL_ARG_BIAS, r.bias_mem);
  torch::Tensor scratch_buf;
  if (r.scratch.get_size() > 0) {
    scratch_buf = buffer(r.scratch);
    args.emplace(DNNL_ARG_SCRATCHPAD, dnnl::memory(r.scratch, eng, scratch_buf.data_ptr()));
  }
  r.conv.execute(strm, args);
  if (r.dst != r.dst_nhwc) dnnl::reorder(dst, user_dst).execute(strm, dst, user_dst);
  strm.wait();
  return y;
}
#else
std::shared_ptr<void> make_winograd(const torch::Tensor&, const torch::Tensor&, int64_t, int64_t,
                                    const std::array<int64_t, 4>&, bool) {
  return nullptr;
}
torch::Tensor run_winograd(const torch::Tensor&, const std::shared_ptr<void>&) {
  TORCH_CHECK(false, "PackedConv: built without oneDNN's headers (no Winograd kernel)");
}
#endif

// A layer shape and input size: what a kernel choice is kept for, process-wide.
struct ChoiceKey {
  std::array<int64_t, 4> weight, size;
  int64_t stride, padding;
  bool bias, relu;
  bool operator<(const ChoiceKey& o) const {
    return std::tie(weight, size, stride, padding, bias, relu) <
           std::tie(o.weight, o.size, o.stride, o.padding, o.bias, o.relu);
  }
};

// One lock for every PackedConv's bookkeeping and the choices (a model shared by two
// threads, such as a registry's published model, meets a new size in both at once); held
// for the lookup, and for packing and timing on the first input of a size, never for the
// convolution itself.
std::mutex& bookkeeping_mutex() {
  static std::mutex m;
  return m;
}

// Guarded by bookkeeping_mutex().
std::map<ChoiceKey, ConvKernel>& kernel_choices() {
  static std::map<ChoiceKey, ConvKernel> m;
  return m;
}

const char* kernel_name(ConvKernel k) {
  return k == ConvKernel::kPrepacked ? "prepacked"
                                     : (k == ConvKernel::kOneCall ? "one call" : "Winograd");
}

thread_local int64_t sizes_met_here = 0;

// RCVC_CONV_KERNEL in the environment (prepacked, one_call or winograd): the kernel every
// PackedConv of the process takes wherever it applies, as switches().forced_conv_kernel does
// (which, when set, wins). For processes whose outputs are compared value for value: each process
// times its own kernel choices, and Winograd's rounding differs from the direct kernels'
// by ~1e-6 of the output, so two processes may differ by that much. Unset: the measured
// choice. Another value: said on stderr once, and the measured choice.
int env_conv_kernel() {
  static const int k = [] {
    const char* v = std::getenv("RCVC_CONV_KERNEL");
    if (v == nullptr || *v == '\0') return -1;
    const std::string s(v);
    if (s == "prepacked") return static_cast<int>(ConvKernel::kPrepacked);
    if (s == "one_call") return static_cast<int>(ConvKernel::kOneCall);
    if (s == "winograd") return static_cast<int>(ConvKernel::kWinograd);
    std::fprintf(stderr,
                 "rcvc: RCVC_CONV_KERNEL='%s' is not a kernel (prepacked, one_call, winograd): "
                 "choosing each convolution's kernel by timing\n",
                 v);
    return -1;
  }();
  return k;
}

}  // namespace

std::atomic<int64_t>& PackedConv::runs() {
  static std::atomic<int64_t> n{0};
  return n;
}

std::atomic<int64_t>& PackedConv::unpacked_runs() {
  static std::atomic<int64_t> n{0};
  return n;
}

std::atomic<int64_t>& PackedConv::winograd_runs() {
  static std::atomic<int64_t> n{0};
  return n;
}

bool PackedConv::winograd_available(const std::array<int64_t, 4>& weight,
                                    const std::array<int64_t, 4>& size, int64_t stride,
                                    int64_t padding, bool bias) {
#ifdef RCVC_HAVE_DNNL
  return switches().winograd_inference &&
         winograd_pd(weight, size, stride, padding, bias, false, nullptr).has_value();
#else
  (void)weight, (void)size, (void)stride, (void)padding, (void)bias;
  return false;
#endif
}

std::atomic<int64_t>& PackedConv::sizes_met() {
  static std::atomic<int64_t> n{0};
  return n;
}

int64_t PackedConv::sizes_met_on_this_thread() { return sizes_met_here; }

std::atomic<int64_t>& PackedConv::kernel_timings() {
  static std::atomic<int64_t> n{0};
  return n;
}

void PackedConv::clear() {
  for (auto& e : entries_) {
    e.context = c10::IValue();
    e.winograd.reset();
  }
  weight_ptr_ = nullptr;
}

c10::optional<torch::Tensor> PackedConv::run(const torch::Tensor& x, const torch::Tensor& weight,
                                             const torch::Tensor& bias, int64_t stride,
                                             int64_t padding, bool relu) {
  if (!switches().prepacked_inference || x.dim() != 4 || !x.device().is_cpu() ||
      x.scalar_type() != torch::kFloat || weight.scalar_type() != torch::kFloat ||
      torch::GradMode::is_enabled() || !at::hasMKLDNN() || !pack_ops().available)
    return c10::nullopt;
  ConvKernel kernel = ConvKernel::kPrepacked;
  c10::IValue pack;
  std::shared_ptr<void> wino;
  {
    std::lock_guard<std::mutex> lock(bookkeeping_mutex());
    const void* wptr = weight.data_ptr();
    const int64_t wver = weight.is_inference() ? -1 : static_cast<int64_t>(weight._version());
    const void* bptr = bias.defined() ? bias.data_ptr() : nullptr;
    if (relu != relu_) entries_.clear();  // another operation: its choices are not these
    if (wptr != weight_ptr_ || wver != weight_version_ || bptr != bias_ptr_ || relu != relu_) {
      clear();  // new weights: repack (the choices stay: the same shapes)
      weight_ptr_ = wptr;
      weight_version_ = wver;
      bias_ptr_ = bptr;
      relu_ = relu;
    }
    const std::array<int64_t, 4> size{x.size(0), x.size(1), x.size(2), x.size(3)};
    const int forced = switches().forced_conv_kernel >= 0 ? switches().forced_conv_kernel.load()
                                                          : env_conv_kernel();
    Entry* e = nullptr;
    for (auto& it : entries_) {
      if (it.size == size) e = &it;
    }
    if (e != nullptr && forced >= 0 && static_cast<int>(e->kernel) != forced) {
      e->kernel = static_cast<ConvKernel>(forced);  // a test switched kernels
      e->context = c10::IValue();
      e->winograd.reset();
    }
    if (e == nullptr) {  // the first input of this size: choose the kernel, make the pack
      sizes_met().fetch_add(1, std::memory_order_relaxed);
      ++sizes_met_here;
      if (entries_.size() >= kMaxSizes) entries_.erase(entries_.begin());
      const ChoiceKey key{{weight.size(0), weight.size(1), weight.size(2), weight.size(3)},
                          size,
                          stride,
                          padding,
                          bias.defined(),
                          relu};
      entries_.push_back({size, ConvKernel::kPrepacked, c10::IValue(), nullptr});
      e = &entries_.back();
      const auto known = kernel_choices().find(key);
      if (forced >= 0) {
        e->kernel = static_cast<ConvKernel>(forced);
      } else if (!switches().measured_kernel_choice) {
        // always prepacked (e->context is made below)
      } else if (known != kernel_choices().end()) {
        e->kernel = known->second;  // met before by a layer of the same shape: no timing
      } else {
        kernel_timings().fetch_add(1, std::memory_order_relaxed);
        const c10::IValue fresh = make_pack(weight, bias, stride, padding, size, relu);
        const double packed = best_time([&] { run_pack(x, fresh); });
        const double unpacked =
            best_time([&] { run_unpacked(x, weight, bias, stride, padding, relu); });
        std::shared_ptr<void> w;
        if (switches().winograd_inference)
          w = make_winograd(weight, bias, stride, padding, size, relu);
        const double winograd = w ? best_time([&] { run_winograd(x, w); }) : 1e30;
        e->kernel = ConvKernel::kPrepacked;
        double best = packed;
        if (unpacked < best) best = unpacked, e->kernel = ConvKernel::kOneCall;
        if (winograd < best) best = winograd, e->kernel = ConvKernel::kWinograd;
        if (e->kernel == ConvKernel::kPrepacked) e->context = fresh;
        if (e->kernel == ConvKernel::kWinograd) e->winograd = w;
        kernel_choices()[key] = e->kernel;
        static const bool log = std::getenv("RCVC_KERNEL_LOG") != nullptr;
        char wino_ms[32];
        std::snprintf(wino_ms, sizeof wino_ms, "%.3f ms", winograd * 1e3);
        if (log)
          std::fprintf(stderr,
                       "rcvc kernel choice: [%ld, %ld, %ld, %ld] -> %ld, k%ld s%ld: prepacked "
                       "%.3f ms, one call %.3f ms, Winograd %s: %s\n",
                       long(size[0]), long(size[1]), long(size[2]), long(size[3]),
                       long(weight.size(0)), long(weight.size(2)), long(stride), packed * 1e3,
                       unpacked * 1e3, w ? wino_ms : "n/a", kernel_name(e->kernel));
      }
    }
    // The kernel's pack, made on its first use (after a choice, a clear() or a forced switch).
    // A Winograd entry whose primitive oneDNN cannot make (forced where it does not apply:
    // another kernel size or stride, a CPU without AVX-512) runs the prepacked kernel, and
    // tries again only after clear(): its prepacked pack marks it.
    kernel = e->kernel;
    if (kernel == ConvKernel::kWinograd && !e->winograd && e->context.isNone())
      e->winograd = make_winograd(weight, bias, stride, padding, size, relu);
    if (kernel == ConvKernel::kWinograd && !e->winograd) kernel = ConvKernel::kPrepacked;
    if (kernel == ConvKernel::kPrepacked && e->context.isNone())
      e->context = make_pack(weight, bias, stride, padding, size, relu);
    pack = e->context;  // (reference-counted handles: valid after the lock is released)
    wino = e->winograd;
  }
  if (kernel == ConvKernel::kOneCall) {
    unpacked_runs().fetch_add(1, std::memory_order_relaxed);
    return run_unpacked(x, weight, bias, stride, padding, relu);
  }
  if (kernel == ConvKernel::kWinograd) {
    winograd_runs().fetch_add(1, std::memory_order_relaxed);
    return run_winograd(x, wino);
  }
  runs().fetch_add(1, std::memory_order_relaxed);
  return run_pack(x, pack);
}

}  // namespace core
}  // namespace rcvc_depth
