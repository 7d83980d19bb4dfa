// Procedural texture: value noise on a hashed lattice, summed over octaves, with a
// footprint-aware fade so octaves finer than a pixel do not alias.
#pragma once

#include <cstdint>

namespace rcvc_depth {
namespace core {
namespace synth {

// Smooth noise in [-1, 1] at (x, y); `seed` selects an independent field.
float value_noise(double x, double y, uint32_t seed);

// Fractal sum of `octaves` value-noise layers starting at `frequency` (cycles per
// unit), each octave doubling the frequency and halving the amplitude. Octaves whose
// wavelength is below two `footprint`s (the size of one pixel on the surface) fade
// out. Result roughly in [-1, 1].
float fbm(double x, double y, double frequency, int octaves, double footprint, uint32_t seed);

}  // namespace synth
}  // namespace core
}  // namespace rcvc_depth
