#include "rcvc_depth/core/switches.h"

namespace rcvc_depth {
namespace core {

Switches& switches() {
  static Switches s;
  return s;
}

}  // namespace core
}  // namespace rcvc_depth
