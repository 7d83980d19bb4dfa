// The networks' outputs on the frames of a stream, kept for the next windows of the online
// adaptation: successive windows (t-1, t, t+1), (t, t+1, t+2) share two of their three
// frames, and with the same weights the same input gives the same output. So a window
// whose weights did not change since the last needs one new DepthNet forward instead of
// three, one new PoseNet pair instead of two (PoseNet sees a pair in temporal order, so
// (t, t+1) is the same input as the earlier window's) and one new OffsetNet feature
// extraction instead of three.
//
// Inputs are recognised by their values (torch::equal: size, dtype and every element),
// never by pointer, so the caller prepares each window's frames as it likes. A memo holds
// the last `capacity` inputs of each kind. It is used only without autograd; whoever owns
// the weights clears it when they change (OnlineAdapter: after every optimiser step and
// rollback).
#pragma once

#include <torch/torch.h>

#include <deque>
#include <utility>
#include <vector>

#include "rcvc_depth/core/nets/depth_decoder.h"

namespace rcvc_depth {
namespace core {

// Values of type V by input tensor, the newest first; at most `capacity` of them.
template <typename V>
class InputMemo {
 public:
  explicit InputMemo(size_t capacity = 6) : capacity_(capacity) {}
  // The value stored for an input equal to `input`, or null (counted as a hit or a miss).
  const V* find(const torch::Tensor& input) {
    for (const auto& e : entries_) {
      if (e.first.sizes() == input.sizes() && e.first.scalar_type() == input.scalar_type() &&
          e.first.device() == input.device() && torch::equal(e.first, input)) {
        ++hits_;
        return &e.second;
      }
    }
    ++misses_;
    return nullptr;
  }
  // Keeps a copy of `input` (a caller writing into its tensor later changes nothing here).
  void add(const torch::Tensor& input, V value) {
    if (capacity_ == 0) return;
    entries_.emplace_front(input.clone(), std::move(value));
    while (entries_.size() > capacity_) entries_.pop_back();
  }
  void clear() { entries_.clear(); }
  size_t size() const { return entries_.size(); }
  long hits() const { return hits_; }
  long misses() const { return misses_; }

 private:
  size_t capacity_;
  std::deque<std::pair<torch::Tensor, V>> entries_;
  long hits_ = 0, misses_ = 0;
};

// The values for `inputs`, in order: those `memo` knows (null: no memo) taken from it, the
// others from one call of `compute` on them (in their order; one value each), then added to
// the memo. The three networks' memoised forwards (DepthNet per frame, PoseNet per pair,
// OffsetNet's Phi per image) batch what `compute` gets as they can.
template <typename V, typename Compute>
std::vector<V> recall_or_compute(InputMemo<V>* memo, const std::vector<torch::Tensor>& inputs,
                                 Compute&& compute) {
  std::vector<V> out(inputs.size());
  std::vector<size_t> todo;
  std::vector<torch::Tensor> unknown;
  for (size_t k = 0; k < inputs.size(); ++k) {
    const V* known = memo ? memo->find(inputs[k]) : nullptr;
    if (known) {
      out[k] = *known;
    } else {
      todo.push_back(k);
      unknown.push_back(inputs[k]);
    }
  }
  if (todo.empty()) return out;
  std::vector<V> fresh = compute(unknown);
  TORCH_CHECK(fresh.size() == todo.size(), "recall_or_compute: ", fresh.size(),
              " values computed for ", todo.size(), " inputs");
  for (size_t i = 0; i < todo.size(); ++i) {
    if (memo) memo->add(unknown[i], fresh[i]);
    out[todo[i]] = std::move(fresh[i]);
  }
  return out;
}

// PoseNet's (axisangle, translation), each [B, 2, 1, 3], of one image pair.
using PoseParameters = std::pair<torch::Tensor, torch::Tensor>;

struct ForwardMemo {
  explicit ForwardMemo(size_t capacity = 6) : depth(capacity), pose(capacity), phi(capacity) {}
  InputMemo<DepthDecoderOutput> depth;  // by DepthNet input [1, 3, H, W]
  InputMemo<PoseParameters> pose;       // by PoseNet input pair [1, 6, H, W]
  InputMemo<torch::Tensor> phi;         // OffsetNet's Phi(I) by image
  void clear() {
    depth.clear();
    pose.clear();
    phi.clear();
  }
};

}  // namespace core
}  // namespace rcvc_depth
