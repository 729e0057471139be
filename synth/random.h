// Deterministic randomness for the synthetic world. std:: distributions differ between standard
// libraries, so uniforms and normals are computed here from raw engine bits or from hashes.
#pragma once

#include <cstdint>
#include <random>

namespace hsdslam::synth {

// SplitMix64 finaliser: a strong 64-bit mix, used to derive independent streams.
uint64_t Mix64(uint64_t x);
uint64_t HashCombine(uint64_t a, uint64_t b);
uint64_t HashCombine(uint64_t a, uint64_t b, uint64_t c);
uint64_t HashCombine(uint64_t a, uint64_t b, uint64_t c, uint64_t d);

// Uniform in [0, 1) from the top 53 bits of one draw.
double Uniform01(std::mt19937_64& rng);
double Uniform(std::mt19937_64& rng, double lo, double hi);
// Integer in [lo, hi] (inclusive); a tiny modulo bias is irrelevant here.
int UniformInt(std::mt19937_64& rng, int lo, int hi);
// Standard normal by Box-Muller (two draws per value, no cached state).
double Normal(std::mt19937_64& rng);
// Approximately standard normal from one draw (sum of four 16-bit uniforms, Irwin-Hall): cheap
// enough for per-pixel sensor noise, bounded at +-3.46 sigma.
double NormalFast(std::mt19937_64& rng);
bool Bernoulli(std::mt19937_64& rng, double p);

// Stateless versions for per-pixel use: [0, 1) from a hash key.
inline float HashUnit(uint64_t key) {
  return static_cast<float>(Mix64(key) >> 40) * (1.0f / 16777216.0f);
}

// Smooth value noise in [-1, 1]: hashed lattice values with smoothstep interpolation.
float ValueNoise2(float x, float y, uint64_t seed);
float ValueNoise3(float x, float y, float z, uint64_t seed);

}  // namespace hsdslam::synth
