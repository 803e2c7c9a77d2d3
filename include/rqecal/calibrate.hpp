#pragma once
// The calibration search: NLopt's bounded derivative-free local search (BOBYQA) over the free
// parameters, restarted from its best point until a round no longer improves.
#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "rqecal/calibration.hpp"
#include "rqecal/cost.hpp"
#include "rqecal/geometry.hpp"

namespace rqecal {

struct CalibrationProgress {
  int stage = 0;  // in a kernel schedule (calibrate_coarse_to_fine); 0 otherwise
  int evaluation = 0;
  int round = 0;
  Calibration current;
  double cost = 0;
  double best_cost = 0;
};

struct CalibrateOptions {
  Calibration initial;
  // Which parameters the search moves; by default the six of T_C_L.
  std::array<bool, kNumParams> free{true, true, true, true, true, true, false, false};
  // The search box is centred here when set (a schedule keeps the user's box), else at initial.
  std::optional<Calibration> box_centre;
  // Half-widths of the search box around its centre.
  double max_translation = 0.3;       // m
  double max_rotation = deg2rad(20);  // rad
  double max_scale_change = 0.3;      // relative
  double max_time_offset = 0.1;       // s
  // Initial steps of the search, one per kind of parameter.
  double step_translation = 0.02;     // m
  double step_rotation = deg2rad(2);  // rad
  double step_scale = 0.01;           // relative
  double step_time_offset = 0.005;    // s
  // Stop when a step moves every parameter less than xtol * its step (0.2 mm, 0.02 deg, 1e-4
  // scale): far below the errors; 1e-3 took 1.18x the evaluations for no better result.
  double xtol = 1e-2;
  int max_evaluations = 2000;
  int restarts = 2;  // further rounds from the best point, with half the step each
  std::function<void(const CalibrationProgress&)> progress;  // called after every evaluation

  bool IsValid(std::string* why) const;
};

struct CalibrationReport {
  Calibration initial;
  Calibration result;
  double initial_cost = 0;
  double final_cost = 0;
  CostEvaluation final_evaluation;
  int evaluations = 0;
  int repeated_evaluations = 0;  // asked again for the best point: answered without the cost
  int rounds = 0;
  double seconds = 0;                  // the whole search
  double seconds_in_cost = 0;          // inside cost evaluations
  std::string termination;             // NLopt's reason for the last round's end
  bool converged = false;              // ended on a tolerance rather than a limit or a failure
  double radius = 0;                   // m, the (last) cost's neighbour radius
  std::size_t neighbour_searches = 0;  // by the (last) cost: grid builds or pair-list searches

  std::string BriefReport() const;
  // Adds the effort of another search (evaluations, rounds, times): a schedule's stages.
  void add_effort(const CalibrationReport& other);
  // The outcome (result, final cost and evaluation, termination, radius) of `last`, a later
  // search that continued this one; effort and neighbour_searches are the caller's to add.
  void take_outcome(const CalibrationReport& last);
};

// Throws rqecal::Error on invalid options or when NLopt fails.
CalibrationReport calibrate(CostFunction& cost, const CalibrateOptions& options);

// One stage of a coarse-to-fine kernel schedule: a wide kernel first smooths away the local
// minima of the fine one.
struct KernelStage {
  double sigma = 0;        // m
  double radius = 0;       // m, 0: derived from sigma as in CostOptions
  std::size_t stride = 1;  // use every stride-th return of each scan (LidarLog::thinned)
  double xtol = 0;         // the stage's CalibrateOptions::xtol; 0 keeps the caller's
  // Parameters the stage keeps where it starts (when others stay free); the default coarse stages
  // hold z, which wide kernels let drift along a z-pitch valley (docs/cost.md).
  std::array<bool, kNumParams> hold{};
  double skin = -1;   // m, the stage's neighbour skin; < 0: CostFunction::set_default_skin
  int restarts = -1;  // the stage's CalibrateOptions::restarts; < 0 keeps the caller's
  // Whether the stage uses the cost's plane kernel or plane smear (CostOptions). The coarse
  // stages do not: their wide kernels would find the normals on a blurred cloud.
  bool planes = true;
};

// The default coarse stages in front of a search with kernel sigma and radius (0: derived):
// 4x and 2x wider kernels on every 8th and 4th return, z held, isotropic (KernelStage::planes),
// each stopped at a coarser tolerance (1 mm, 0.1 deg, 0.05 % at the default steps) and without
// restarts, since the next stage refines it (the restarts there cost 18 % of the study's
// evaluations, and every 4th and 2nd return 45 % more time, for no accuracy beyond the search's
// spread: bench/RESULTS.md).
std::vector<KernelStage> default_coarse_stages(double sigma, double radius);
constexpr double kCoarseStageXtol = 0.05;  // their xtol, in initial steps

// A search per stage, each from the previous stage's result and inside the box around
// options.initial (so a coarse stage cannot walk the later ones away); `cost_options` gives
// everything but sigma and radius (a radius of 0 is derived at options.initial). The report's
// costs, radius and searches are those of the last stage (its initial_cost is the last stage's
// cost at options.initial); evaluations and times add up over the stages. options.progress hears
// every stage's evaluations, with the stage's index.
CalibrationReport calibrate_coarse_to_fine(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& cost_options,
    const std::vector<KernelStage>& stages, const CalibrateOptions& options,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend);

// Thinning to a budget of pairs. The cost's time grows with the pairs within its radius, and a
// cloud of near walls has several times the partners a point of an open one has (a corridor 1,240
// at the radius, a room 320), so a cap on the points alone leaves such logs several times slower.
struct PairBudgetThinning {
  std::size_t stride = 1;   // every stride-th return of each scan (LidarLog::thinned)
  std::uint64_t pairs = 0;  // the cost's pairs at that stride
  int evaluations = 0;      // cost evaluations spent choosing it
};
// The smallest stride k >= min_stride at which `log`, thinned to every k-th return, has at most
// max_pairs pairs within the cost's radius at `at`. The strides are tried from min_stride's count
// scaled as pairs ~ k^-2 (k times fewer points, each with k times fewer partners along the other
// scans), then stepped up or down by one evaluation each: about three evaluations in all. Taken
// as falling with k, as it does but for a few pairs on small logs.
PairBudgetThinning stride_for_pair_budget(
    const LidarLog& log, const Trajectory& trajectory, const CostOptions& options,
    const Calibration& at, std::uint64_t max_pairs, std::size_t min_stride,
    const std::function<std::unique_ptr<CostBackend>()>& make_backend);

// An upper bound on the longest side of the world cloud anywhere in the search box, m: the
// trajectory's box at the largest scale the box allows, widened on each side by the farthest
// return and the largest lever arm. A float grid (OpenClOptions::grid_float) takes clouds up to
// kGridFloatMaxExtent.
double world_extent_bound(const LidarLog& log, const Trajectory& trajectory,
                          const CalibrateOptions& options);
// Whether a float grid takes every cloud of a search with these stages (calibrate_coarse_to_fine,
// the last stage included): world_extent_bound, widened by the widest stage's radius and skin on
// each side, within kGridFloatMaxExtent. A radius of 0 is taken as derived without pose
// covariance.
bool float_grid_fits(const LidarLog& log, const Trajectory& trajectory,
                     const CalibrateOptions& options, const CostOptions& cost_options,
                     const std::vector<KernelStage>& stages);

}  // namespace rqecal
