// losses.png of a training run: the loss curves on a log scale, one colour per term.
#pragma once

#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {

// rows: {step, term 1, term 2, ...} per logged step; names: "step" and the terms' names.
// Writes the PNG atomically; nothing with fewer than two rows.
void plot_losses(const std::vector<std::vector<double>>& rows,
                 const std::vector<std::string>& names, const std::string& path);

}  // namespace core
}  // namespace rcvc_depth
