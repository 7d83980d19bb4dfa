// The native checkpoint format (.rcvc, see docs/checkpoint_format.md): weights of
// every network plus a model card, no pickling, written atomically.
#pragma once

#include <torch/torch.h>

#include <map>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "rcvc_depth/core/geometry/camera.h"

namespace rcvc_depth {
namespace core {

// Every failure to read, parse or apply a checkpoint; the message names the file.
class CheckpointError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct ModelCard {
  int num_layers = 18;
  int height = 192;  // network input size, multiples of 32
  int width = 640;
  double min_depth = kMinDepth;
  double max_depth = kMaxDepth;
  bool metric = false;       // depth_scale * depth is in metres
  double depth_scale = 1.0;  // 5.4 for stereo-trained Monodepth2 models
  // > 0: the network predicts depth as a camera with fx / width = focal_reference would see
  // it; a camera with fx / width = r gets depth_scale * (r / focal_reference) * that (so one
  // network serves many focal lengths: rcvc_train --focal-reference). 0: no such scaling.
  double focal_reference = 0.0;
  std::string trained_on = "untrained";
  std::string source = "rcvc_depth";
  std::map<std::string, std::string> extra;  // unknown keys, kept as read

  std::string to_text() const;
  // `file` only names the origin in error messages.
  static ModelCard parse(const std::string& text, const std::string& file);
  // Throws CheckpointError naming `file` when a value is out of range.
  void validate(const std::string& file) const;
};

struct Checkpoint {
  ModelCard card;
  std::vector<std::pair<std::string, torch::Tensor>> tensors;  // in file order
  std::string path;       // where it was loaded from (for messages)
  std::string card_text;  // the card as stored

  // Writes to a temporary file next to `path`, then renames it over `path`.
  // fp16 stores floating tensors as float16 (half the size; loaders upcast).
  void save(const std::string& path, bool fp16 = false) const;
  static Checkpoint load(const std::string& path);
  // Reads the tensors and the raw card text (in card_text) without interpreting the
  // card: for tensor files that are not models, such as test references.
  static Checkpoint load_tensors(const std::string& path);

  bool has_component(const std::string& component) const;
  const torch::Tensor* find(const std::string& name) const;
};

// The mean of checkpoints of one model (kept checkpoints of a training run: weight
// averaging). Every input holds the same tensors by name, shape and dtype, in any order
// (else CheckpointError naming the first file and the one that differs); floating tensors
// are averaged element by element in double precision, the others (batch norm's
// num_batches_tracked) taken from the last input. The card is the last input's, with
// extra "averaged_from" listing the inputs' paths. At least one input.
Checkpoint average_checkpoints(const std::vector<Checkpoint>& inputs);

// Appends the parameters and buffers of `module` under "<component>.<name>": copies, or
// with copy = false the module's own tensors (for saving right away without a second
// copy of the weights).
void add_module_state(Checkpoint& ckpt, const torch::nn::Module& module,
                      const std::string& component, bool copy = true);

// Copies "<component>.*" tensors into the parameters and buffers of `module`.
// Strict: every module tensor must be present with the same shape and no
// unknown "<component>.*" tensor may remain; errors list what differs.
void load_module_state(torch::nn::Module& module, const Checkpoint& ckpt,
                       const std::string& component);

}  // namespace core
}  // namespace rcvc_depth
