// Small helpers the benchmark programs share.
#pragma once

#include <algorithm>
#include <fstream>
#include <string>
#include <vector>

namespace rcvc_bench {

// Peak resident set size of this process so far (VmHWM), kB.
inline long vm_hwm_kb() {
  std::ifstream in("/proc/self/status");
  std::string key;
  long value = 0;
  while (in >> key) {
    if (key == "VmHWM:") {
      in >> value;
      return value;
    }
    in.ignore(1 << 12, '\n');
  }
  return value;
}

inline double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace rcvc_bench
