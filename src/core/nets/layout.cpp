#include "rcvc_depth/core/nets/layout.h"

#include <ATen/core/dispatch/Dispatcher.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <mutex>
#include <string>
#include <tuple>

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

// true: prepacked, false: one oneDNN call. Guarded by bookkeeping_mutex().
std::map<ChoiceKey, bool>& kernel_choices() {
  static std::map<ChoiceKey, bool> m;
  return m;
}

thread_local int64_t sizes_met_here = 0;

}  // namespace

std::atomic<int64_t>& PackedConv::runs() {
  static std::atomic<int64_t> n{0};
  return n;
}

std::atomic<int64_t>& PackedConv::unpacked_runs() {
  static std::atomic<int64_t> n{0};
  return n;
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
  for (auto& e : entries_) e.context = c10::IValue();
  weight_ptr_ = nullptr;
}

c10::optional<torch::Tensor> PackedConv::run(const torch::Tensor& x, const torch::Tensor& weight,
                                             const torch::Tensor& bias, int64_t stride,
                                             int64_t padding, bool relu) {
  if (!prepacked_inference_enabled() || x.dim() != 4 || !x.device().is_cpu() ||
      x.scalar_type() != torch::kFloat || weight.scalar_type() != torch::kFloat ||
      torch::GradMode::is_enabled() || !at::hasMKLDNN() || !pack_ops().available)
    return c10::nullopt;
  bool prepacked = true;
  c10::IValue pack;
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
    Entry* e = nullptr;
    for (auto& it : entries_) {
      if (it.size == size) e = &it;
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
      const auto known = kernel_choices().find(key);
      entries_.push_back({size, true, c10::IValue()});
      e = &entries_.back();
      if (!measured_kernel_choice()) {
        // always prepacked (e->context is made below)
      } else if (known != kernel_choices().end()) {
        e->prepacked = known->second;  // met before by a layer of the same shape: no timing
      } else {
        kernel_timings().fetch_add(1, std::memory_order_relaxed);
        const c10::IValue fresh = make_pack(weight, bias, stride, padding, size, relu);
        const double packed = best_time([&] { run_pack(x, fresh); });
        const double unpacked =
            best_time([&] { run_unpacked(x, weight, bias, stride, padding, relu); });
        e->prepacked = packed <= unpacked;
        if (e->prepacked) e->context = fresh;
        kernel_choices()[key] = e->prepacked;
        static const bool log = std::getenv("RCVC_KERNEL_LOG") != nullptr;
        if (log)
          std::fprintf(stderr,
                       "rcvc kernel choice: [%ld, %ld, %ld, %ld] -> %ld, k%ld s%ld: prepacked "
                       "%.3f ms, one call %.3f ms: %s\n",
                       long(size[0]), long(size[1]), long(size[2]), long(size[3]),
                       long(weight.size(0)), long(weight.size(2)), long(stride), packed * 1e3,
                       unpacked * 1e3, e->prepacked ? "prepacked" : "one call");
      }
    }
    prepacked = e->prepacked;
    if (prepacked && e->context.isNone())
      e->context = make_pack(weight, bias, stride, padding, size, relu);
    pack = e->context;  // (a reference-counted handle: valid after the lock is released)
  }
  if (!prepacked) {
    unpacked_runs().fetch_add(1, std::memory_order_relaxed);
    return run_unpacked(x, weight, bias, stride, padding, relu);
  }
  runs().fetch_add(1, std::memory_order_relaxed);
  return run_pack(x, pack);
}

}  // namespace core
}  // namespace rcvc_depth
