#include "rqecal/sweep.hpp"

#include "rqecal/error.hpp"

namespace rqecal {

bool SweepOptions::IsValid(std::string* why) const {
  auto bad = [why](const std::string& what) {
    if (why) *why = what;
    return false;
  };
  if (!(translation > 0) || !(rotation > 0) || !(scale > 0) || !(time_offset > 0)) {
    return bad("sweep half-widths must be positive");
  }
  if (!(scale < 1)) return bad("the scale sweep must stay below 100 %");
  if (steps < 2 || steps > 10000) return bad("steps must be from 2 to 10000");
  return true;
}

std::vector<SweepSample> sweep(CostFunction& cost, const Calibration& centre,
                               const SweepOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("invalid sweep options: " + why);
  cost.resolve_radius(centre);
  const double widths[kNumParams] = {options.translation, options.translation, options.translation,
                                     options.rotation,    options.rotation,    options.rotation,
                                     options.scale,       options.time_offset};
  std::vector<SweepSample> samples;
  for (int p = 0; p < kNumParams; ++p) {
    if (!options.params[p]) continue;
    for (int k = 0; k < options.steps; ++k) {
      const double offset = widths[p] * (2.0 * k / (options.steps - 1) - 1.0);
      auto values = centre.to_array();
      values[p] += p == kScale ? offset * centre.scale : offset;
      const CostEvaluation e = cost.evaluate(Calibration::from_array(values));
      samples.push_back({p, offset, e.cost, e.pairs});
    }
  }
  return samples;
}

}  // namespace rqecal
