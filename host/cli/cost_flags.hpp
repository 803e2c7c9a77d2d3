#pragma once
// The flags that choose the cost model (CostOptions) and the device grid's arithmetic, shared by
// the rqecal subcommands and bench/paper_study so that both take the same names, help and checks.
#include <CLI/CLI.hpp>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "rqecal/calibrate.hpp"
#include "rqecal/cost.hpp"
#include "rqecal/error.hpp"
#include "rqecal/plane_refinement.hpp"

namespace rqecal::cli {

// The whole of `text` as one finite number.
bool parse_finite(const std::string& text, double* value);
// A flag's value: a finite number of at least `low` (or "auto" with or_auto); `what` names it
// in the message.
CLI::Validator at_least(double low, const std::string& what, bool or_auto = false);
// A flag's value: a path that is not empty.
CLI::Validator a_name();
// `v` as printf's %g writes it, for help and notes.
std::string format_g(double v);
// Whether --refine `mode` refines on planes: planes, or auto where the poses are smoothed
// (`smooth_poses` > 0 s).
bool refines_on_planes(const std::string& mode, double smooth_poses);
// Option `name`'s value `flag`: auto (`automatic`) or a whole number from 0 to 100. Throws
// rqecal::Error naming the option.
int parse_auto_count(const std::string& name, const std::string& flag, int automatic);
// --restarts `flag`, a whole number from 0 to 100 or auto, for a search whose result is refined on
// planes (`refines`) or not: auto takes none before the refinement, which moves the result past
// what the restarts polished (over the paper's study 0.70x the evaluations, every error within
// its spread: bench/RESULTS.md), and CalibrateOptions' two otherwise. Throws rqecal::Error.
int search_restarts(const std::string& flag, bool refines);
// --xtol `flag`, a positive number or auto, likewise: auto stops the final stage at the coarse
// stages' kCoarseStageXtol before the refinement (over the paper's study 0.84x the evaluations,
// 0.63x the time, every error within its spread: bench/RESULTS.md), else at CalibrateOptions'.
double search_xtol(const std::string& flag, bool refines);
// The plane refinement as --refine `mode` asks: `refine`'s report, or none where it is not asked
// for. Where `refine` throws rqecal::Error (too few returns on planes), planes passes it on and
// auto hands it to `skipped` and keeps the search's result (none).
// `smoothed` (every return, ranges smoothed over +-smooth_ranges_deg) as refine_on_planes'
// association where that is the refinement's own half angle, else none (it smooths its own):
// the search's smoothing is not done twice.
const LidarLog* association_from(const LidarLog& smoothed, double smooth_ranges_deg,
                                 const PlaneRefinementOptions& refinement);
std::optional<PlaneRefinementReport> refine_or_keep(
    const std::string& mode, double smooth_poses,
    const std::function<PlaneRefinementReport()>& refine,
    const std::function<void(const Error&)>& skipped);

struct CostModelFlags {
  // precision: auto where offered (a search), else double.
  std::string cost, cutoff = "auto", kernel = "auto", precision, plane_normal_radius = "auto";
  CostOptions options;  // the fields the flags set directly; the rest come in cost_options()
  double pose_sigma_rot_deg = 0;
  double plane_max_tilt_deg = 90;
  bool auto_precision = false;  // --precision auto is offered (a search: calibrate, paper_study)

  CostModelFlags(std::string default_cost, bool allow_auto_precision)
      : cost(std::move(default_cost)),
        precision(allow_auto_precision ? "auto" : "double"),
        auto_precision(allow_auto_precision) {}

  void add(CLI::App* cmd);

  // The options the flags name, checked (throws rqecal::Error), for poses with this white
  // rotation noise (rad; --plane-normal-radius auto). device_grid stays at its default.
  CostOptions cost_options(double white_rotation = 0) const;

  // Whether the device grid runs in float: --precision float, or auto where the search's cloud
  // fits float's range (float_grid_fits). `grid`: the device grid is the neighbour search.
  bool grid_float(bool grid, const LidarLog& log, const Trajectory& trajectory,
                  const CalibrateOptions& calibrate, const CostOptions& cost_options,
                  const std::vector<KernelStage>& stages) const;
};

}  // namespace rqecal::cli
