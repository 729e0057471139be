#include "synth/random.h"

#include <cmath>
#include <numbers>

namespace hsdslam::synth {

uint64_t Mix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

uint64_t HashCombine(uint64_t a, uint64_t b) { return Mix64(a ^ (Mix64(b) + 0x632be59bd9b4e019ULL)); }
uint64_t HashCombine(uint64_t a, uint64_t b, uint64_t c) { return HashCombine(HashCombine(a, b), c); }
uint64_t HashCombine(uint64_t a, uint64_t b, uint64_t c, uint64_t d) {
  return HashCombine(HashCombine(a, b, c), d);
}

double Uniform01(std::mt19937_64& rng) {
  return static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);
}

double Uniform(std::mt19937_64& rng, double lo, double hi) { return lo + (hi - lo) * Uniform01(rng); }

int UniformInt(std::mt19937_64& rng, int lo, int hi) {
  const uint64_t span = static_cast<uint64_t>(hi - lo + 1);
  return lo + static_cast<int>(rng() % span);
}

double Normal(std::mt19937_64& rng) {
  // 1 - u keeps the logarithm finite.
  const double u1 = 1.0 - Uniform01(rng);
  const double u2 = Uniform01(rng);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
}

double NormalFast(std::mt19937_64& rng) {
  const uint64_t bits = rng();
  double sum = 0;
  for (int k = 0; k < 4; ++k) sum += static_cast<double>((bits >> (16 * k)) & 0xFFFF);
  // Four 16-bit uniforms: mean 2 * 65535, variance 4 / 12 in units of 65536^2.
  return (sum / 65536.0 - 2.0) * 1.7320508075688772;
}

bool Bernoulli(std::mt19937_64& rng, double p) { return Uniform01(rng) < p; }

namespace {

inline float Smooth(float t) { return t * t * (3.0f - 2.0f * t); }

// One multiply-xor per coordinate and one finaliser: noise is evaluated several times per pixel.
inline float Lattice(int64_t x, int64_t y, int64_t z, uint64_t seed) {
  const uint64_t k = seed ^ (static_cast<uint64_t>(x) * 0x9e3779b97f4a7c15ULL) ^
                     (static_cast<uint64_t>(y) * 0xc2b2ae3d27d4eb4fULL) ^
                     (static_cast<uint64_t>(z) * 0x165667b19e3779f9ULL);
  return HashUnit(k) * 2.0f - 1.0f;
}

}  // namespace

float ValueNoise2(float x, float y, uint64_t seed) {
  const float fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  const float tx = Smooth(x - fx), ty = Smooth(y - fy);
  const float a = Lattice(ix, iy, 0, seed), b = Lattice(ix + 1, iy, 0, seed);
  const float c = Lattice(ix, iy + 1, 0, seed), d = Lattice(ix + 1, iy + 1, 0, seed);
  return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

float ValueNoise3(float x, float y, float z, uint64_t seed) {
  const float fx = std::floor(x), fy = std::floor(y), fz = std::floor(z);
  const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy),
             iz = static_cast<int64_t>(fz);
  const float tx = Smooth(x - fx), ty = Smooth(y - fy), tz = Smooth(z - fz);
  float v[2];
  for (int k = 0; k < 2; ++k) {
    const float a = Lattice(ix, iy, iz + k, seed), b = Lattice(ix + 1, iy, iz + k, seed);
    const float c = Lattice(ix, iy + 1, iz + k, seed), d = Lattice(ix + 1, iy + 1, iz + k, seed);
    const float ab = a + (b - a) * tx, cd = c + (d - c) * tx;
    v[k] = ab + (cd - ab) * ty;
  }
  return v[0] + (v[1] - v[0]) * tz;
}

}  // namespace hsdslam::synth
