#include "rqecal/calibrate.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <limits>
#include <map>
#include <nlopt.hpp>

#include "rqecal/error.hpp"

namespace rqecal {

bool CalibrateOptions::IsValid(std::string* why) const {
  auto bad = [why](const std::string& what) {
    if (why) *why = what;
    return false;
  };
  const auto v = initial.to_array();
  for (int p = 0; p < kNumParams; ++p) {
    if (!std::isfinite(v[p]))
      return bad(std::string("initial ") + param_name(p) + " is not finite");
  }
  if (!(initial.scale > 0)) return bad("initial scale must be positive");
  int n_free = 0;
  for (bool f : free) n_free += f;
  if (n_free == 0) return bad("no free parameter: everything is fixed");
  const double positive[] = {max_translation, max_rotation,     max_scale_change,
                             max_time_offset, step_translation, step_rotation,
                             step_scale,      step_time_offset, xtol};
  const char* names[] = {"max_translation", "max_rotation",     "max_scale_change",
                         "max_time_offset", "step_translation", "step_rotation",
                         "step_scale",      "step_time_offset", "xtol"};
  for (int i = 0; i < 9; ++i) {
    if (!(positive[i] > 0) || !std::isfinite(positive[i])) {
      return bad(std::string(names[i]) + " must be positive");
    }
  }
  if (max_scale_change >= 1) return bad("max_scale_change must be below 1");
  if (max_evaluations < 1) return bad("max_evaluations must be at least 1");
  if (restarts < 0) return bad("restarts must not be negative");
  return true;
}

std::string CalibrationReport::BriefReport() const {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%s after %d evaluations in %d rounds (%.2f s, %.2f s in the cost): cost %.10g -> "
                "%.10g",
                termination.c_str(), evaluations, rounds, seconds, seconds_in_cost, initial_cost,
                final_cost);
  return buf;
}

void CalibrationReport::add_effort(const CalibrationReport& other) {
  evaluations += other.evaluations;
  repeated_evaluations += other.repeated_evaluations;
  rounds += other.rounds;
  seconds += other.seconds;
  seconds_in_cost += other.seconds_in_cost;
}

void CalibrationReport::take_outcome(const CalibrationReport& last) {
  result = last.result;
  final_cost = last.final_cost;
  final_evaluation = last.final_evaluation;
  termination = last.termination;
  converged = last.converged;
  radius = last.radius;
}

namespace {

const char* result_name(nlopt::result r) {
  switch (r) {
    case nlopt::SUCCESS:
      return "success";
    case nlopt::STOPVAL_REACHED:
      return "stopval reached";
    case nlopt::FTOL_REACHED:
      return "ftol reached";
    case nlopt::XTOL_REACHED:
      return "xtol reached";
    case nlopt::MAXEVAL_REACHED:
      return "maxeval reached";
    case nlopt::MAXTIME_REACHED:
      return "maxtime reached";
    default:
      return "failure";
  }
}

// The search runs in normalised coordinates: u = (value - initial) / step, so that one unit is
// one initial step for every kind of parameter.
struct Search {
  CostFunction* cost;
  const CalibrateOptions* options;
  std::vector<int> free;  // parameter index of each search coordinate
  std::array<double, kNumParams> initial, step;
  CalibrationReport* report;
  Calibration best;
  double best_cost = std::numeric_limits<double>::infinity();
  CostEvaluation best_evaluation;
  int round = 0;
  std::exception_ptr error;

  Calibration at(const double* u) const {
    auto v = initial;
    for (std::size_t k = 0; k < free.size(); ++k) v[free[k]] += u[k] * step[free[k]];
    return Calibration::from_array(v);
  }

  double evaluate(const double* u) {
    const Calibration c = at(u);
    // BOBYQA starts every round at the best point so far, and its first round at the point
    // evaluated for initial_cost: the same bits give the same cost, so it is not paid again.
    const auto values = c.to_array(), best_values = best.to_array();
    if (best_cost < std::numeric_limits<double>::infinity() &&
        std::memcmp(values.data(), best_values.data(), sizeof values) == 0) {
      ++report->repeated_evaluations;
      return best_cost;
    }
    const CostEvaluation e = cost->evaluate(c);
    ++report->evaluations;
    report->seconds_in_cost += e.seconds;
    if (e.cost < best_cost) {
      best_cost = e.cost;
      best = c;
      best_evaluation = e;
    }
    if (options->progress) {
      options->progress({0, report->evaluations, round, c, e.cost, best_cost});
    }
    return e.cost;
  }

  static double objective(unsigned n, const double* u, double* grad, void* data) {
    (void)n;
    (void)grad;  // derivative-free
    auto* self = static_cast<Search*>(data);
    try {
      return self->evaluate(u);
    } catch (...) {
      self->error = std::current_exception();
      throw nlopt::forced_stop();
    }
  }
};

}  // namespace

CalibrationReport calibrate(CostFunction& cost, const CalibrateOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("invalid calibration options: " + why);
  const auto start = std::chrono::steady_clock::now();

  CalibrationReport report;
  report.initial = options.initial;
  Search search;
  search.cost = &cost;
  search.options = &options;
  search.initial = options.initial.to_array();
  search.report = &report;
  const double steps[] = {options.step_translation,
                          options.step_translation,
                          options.step_translation,
                          options.step_rotation,
                          options.step_rotation,
                          options.step_rotation,
                          options.step_scale * options.initial.scale,
                          options.step_time_offset};
  const auto box_centre = options.box_centre.value_or(options.initial).to_array();
  const double bounds[] = {options.max_translation,
                           options.max_translation,
                           options.max_translation,
                           options.max_rotation,
                           options.max_rotation,
                           options.max_rotation,
                           options.max_scale_change * box_centre[kScale],
                           options.max_time_offset};
  std::vector<double> lower, upper;
  for (int p = 0; p < kNumParams; ++p) {
    search.step[p] = steps[p];
    if (!options.free[p]) continue;
    search.free.push_back(p);
    const double centre = box_centre[p] - search.initial[p];
    lower.push_back((centre - bounds[p]) / steps[p]);
    upper.push_back((centre + bounds[p]) / steps[p]);
    // A start on the box's face (a previous stage's result) may lie outside it by rounding.
    const double slack = 1e-9 * bounds[p] / steps[p];
    if (lower.back() > 0 && lower.back() <= slack) lower.back() = 0;
    if (upper.back() < 0 && upper.back() >= -slack) upper.back() = 0;
    if (!(lower.back() <= 0 && 0 <= upper.back())) {
      throw Error(std::string("the initial ") + param_name(p) + " lies outside the search box");
    }
  }
  const unsigned n = static_cast<unsigned>(search.free.size());

  cost.resolve_radius(options.initial);
  std::vector<double> u(n, 0.0);
  report.initial_cost = search.evaluate(u.data());

  double step = 1.0;
  for (int round = 0; round <= options.restarts; ++round) {
    const int left = options.max_evaluations - report.evaluations;
    if (left <= 0) {
      report.termination = "maxeval reached";
      break;
    }
    search.round = round;
    report.rounds = round + 1;
    const double before = search.best_cost;
    // Start each round from the best point so far.
    const auto best = search.best.to_array();
    for (unsigned k = 0; k < n; ++k) {
      const int p = search.free[k];
      // A previous stage may end on the box's face; rounding must not put the start outside.
      u[k] = std::clamp((best[p] - search.initial[p]) / search.step[p], lower[k], upper[k]);
    }
    nlopt::opt opt(nlopt::LN_BOBYQA, n);
    opt.set_lower_bounds(lower);
    opt.set_upper_bounds(upper);
    opt.set_min_objective(&Search::objective, &search);
    opt.set_xtol_abs(options.xtol);
    opt.set_maxeval(left);
    // BOBYQA wants its initial trust region to fit inside the box.
    std::vector<double> initial_step(n);
    for (unsigned k = 0; k < n; ++k) initial_step[k] = std::min(step, 0.45 * (upper[k] - lower[k]));
    opt.set_initial_step(initial_step);
    double value = 0;
    try {
      report.termination = result_name(opt.optimize(u, value));
    } catch (const nlopt::forced_stop&) {
      if (search.error) std::rethrow_exception(search.error);
      report.termination = "forced stop";
    } catch (const nlopt::roundoff_limited&) {
      report.termination = "roundoff limited";
    } catch (const std::invalid_argument& e) {
      throw Error(std::string("NLopt rejected the search setup: ") + e.what());
    } catch (const std::bad_alloc&) {
      throw Error("NLopt ran out of memory");
    } catch (const std::runtime_error& e) {
      if (search.error) std::rethrow_exception(search.error);
      report.termination = std::string("failure (") + e.what() + ")";
    }
    if (!(search.best_cost < before)) break;  // this round found nothing better: done
    step *= 0.5;
  }

  report.result = search.best;
  report.final_cost = search.best_cost;
  report.final_evaluation = search.best_evaluation;
  report.converged = report.termination == "xtol reached" || report.termination == "ftol reached" ||
                     report.termination == "success" || report.termination == "roundoff limited";
  report.radius = cost.radius();
  report.neighbour_searches = cost.neighbour_searches();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace rqecal

namespace rqecal {

std::vector<KernelStage> default_coarse_stages(double sigma, double radius) {
  const double r = radius_without_pose_noise(radius, sigma, CostOptions{}.radius_stddevs);
  std::vector<KernelStage> stages = {{4 * sigma, 4 * r, 8, kCoarseStageXtol},
                                      {2 * sigma, 2 * r, 4, kCoarseStageXtol}};
  for (KernelStage& stage : stages) {
    stage.hold[kZ] = true;
    stage.restarts = 0;
    stage.planes = false;
  }
  return stages;
}

CalibrationReport calibrate_coarse_to_fine(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& cost_options,
    const std::vector<KernelStage>& stages, const CalibrateOptions& options,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend) {
  if (stages.empty()) throw Error("a kernel schedule needs at least one stage");
  CalibrateOptions stage_options = options;
  stage_options.box_centre = options.box_centre.value_or(options.initial);
  CalibrationReport total;
  for (std::size_t s = 0; s < stages.size(); ++s) {
    CostOptions o = cost_options;
    o.sigma = stages[s].sigma;
    o.radius = stages[s].radius;
    if (!stages[s].planes) {
      o.plane_smear = 0;
      o.plane_kernel = false;
    }
    const LidarLog thinned = stages[s].stride > 1 ? log.thinned(stages[s].stride) : LidarLog{};
    CostFunction cost(stages[s].stride > 1 ? thinned : log, trajectory, o, make_backend());
    cost.resolve_radius(options.initial);
    if (stages[s].skin >= 0) {
      cost.set_skin(stages[s].skin);
    } else {
      cost.set_default_skin(options.initial);
    }
    CalibrateOptions this_stage = stage_options;
    if (stages[s].xtol > 0) this_stage.xtol = stages[s].xtol;
    if (stages[s].restarts >= 0) this_stage.restarts = stages[s].restarts;
    auto free = this_stage.free;
    for (int p = 0; p < kNumParams; ++p) free[p] = free[p] && !stages[s].hold[p];
    if (std::count(free.begin(), free.end(), true) > 0) this_stage.free = free;
    if (options.progress) {
      this_stage.progress = [&options, s](const CalibrationProgress& p) {
        CalibrationProgress staged = p;
        staged.stage = static_cast<int>(s);
        options.progress(staged);
      };
    }
    const CalibrationReport r = calibrate(cost, this_stage);
    total.add_effort(r);
    if (s + 1 == stages.size()) {
      const CostEvaluation at_initial = cost.evaluate(options.initial);
      total.initial = options.initial;
      total.initial_cost = at_initial.cost;
      total.take_outcome(r);
      total.neighbour_searches = cost.neighbour_searches();
    }
    stage_options.initial = r.result;
  }
  return total;
}

PairBudgetThinning stride_for_pair_budget(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& options,
    const Calibration& at, std::uint64_t max_pairs, std::size_t min_stride,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend) {
  if (min_stride == 0) throw Error("thinning stride must be at least 1");
  PairBudgetThinning out;
  std::map<std::size_t, std::uint64_t> counted;
  auto pairs_at = [&](std::size_t k) {
    auto it = counted.find(k);
    if (it != counted.end()) return it->second;
    const LidarLog thinned = k > 1 ? log.thinned(k) : LidarLog{};
    CostFunction cost(k > 1 ? thinned : log, trajectory, options, make_backend());
    ++out.evaluations;
    return counted[k] = cost.evaluate(at).pairs;
  };
  const std::uint64_t first = pairs_at(min_stride);
  std::size_t k = min_stride;
  if (first > max_pairs) {
    const double scaled = std::ceil(static_cast<double>(min_stride) *
                                    std::sqrt(static_cast<double>(first) / max_pairs));
    // A stride past every scan's length leaves one return a scan: no further to go.
    std::size_t longest = 1;
    for (std::size_t s = 0; s < log.num_scans(); ++s) {
      longest = std::max(longest, log.scan_begin[s + 1] - log.scan_begin[s]);
    }
    k = std::clamp<std::size_t>(static_cast<std::size_t>(std::min(scaled, 1e9)), min_stride + 1,
                                std::max(longest, min_stride + 1));
    while (k < longest && pairs_at(k) > max_pairs) ++k;
    while (k - 1 > min_stride && pairs_at(k - 1) <= max_pairs) --k;
  }
  out.stride = k;
  out.pairs = pairs_at(k);
  return out;
}

double world_extent_bound(const LidarLog& log, const Trajectory& trajectory,
                          const CalibrateOptions& options) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d hi = -lo;
  for (const Pose& pose : trajectory.poses()) {
    lo = lo.cwiseMin(pose.t_G_C);
    hi = hi.cwiseMax(pose.t_G_C);
  }
  double reach = 0;  // the farthest return from the lidar, m
  for (const Eigen::Vector3d& p : log.points_L) reach = std::max(reach, p.norm());
  const Calibration& centre = options.box_centre.value_or(options.initial);
  const double lever = centre.t_C_L().norm() + std::sqrt(3.0) * options.max_translation;
  const double scale = centre.scale * (1 + options.max_scale_change);
  const double span = trajectory.poses().empty() ? 0 : (hi - lo).maxCoeff();
  return span * scale + 2 * (reach + lever);
}

bool float_grid_fits(const LidarLog& log, const Trajectory& trajectory,
                     const CalibrateOptions& options, const CostOptions& cost_options,
                     const std::vector<KernelStage>& stages) {
  // The grid's box is the cloud's widened by radius + skin on each side (a default skin is at
  // most the pair list's: CostFunction::set_default_skin).
  constexpr double kLargestDefaultSkin =
      std::max(CostFunction::kListSkinPerRadius, CostFunction::kGridSkinPerRadius);
  double margin = 0;
  for (const KernelStage& stage : stages) {
    const double r =
        radius_without_pose_noise(stage.radius, stage.sigma, cost_options.radius_stddevs);
    margin = std::max(margin, r + (stage.skin >= 0 ? stage.skin : kLargestDefaultSkin * r));
  }
  return world_extent_bound(log, trajectory, options) + 2 * margin <= kGridFloatMaxExtent;
}

}  // namespace rqecal
