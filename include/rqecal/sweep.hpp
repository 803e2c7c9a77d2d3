#pragma once
// Single-parameter variation: the cost along one parameter at a time, the others held (the
// paper's figure for checking that each parameter's minimum sits at its true value).
#include <vector>

#include "rqecal/calibration.hpp"
#include "rqecal/cost.hpp"

namespace rqecal {

struct SweepOptions {
  // Half-widths of each parameter's sweep.
  double translation = 0.10;     // m
  double rotation = deg2rad(5);  // rad
  double scale = 0.10;           // relative
  double time_offset = 0.05;     // s
  int steps = 21;                // samples per parameter, odd so that the centre is one
  std::array<bool, kNumParams> params{true, true, true, true, true, true, true, false};
  bool IsValid(std::string* why) const;
};

struct SweepSample {
  int param = 0;      // Param index
  double offset = 0;  // from the centre, in library units (m, rad, relative scale, s)
  double cost = 0;
  std::uint64_t pairs = 0;
};

// Throws rqecal::Error on invalid options or a failing evaluation.
std::vector<SweepSample> sweep(CostFunction& cost, const Calibration& centre,
                               const SweepOptions& options);

}  // namespace rqecal
