// One cost evaluation per backend, on simulated room logs of growing length. Kernel compilation
// and the first upload are excluded (one evaluation before timing).
#include <benchmark/benchmark.h>

#include <cmath>
#include <map>
#include <random>

#include "rqecal/cost.hpp"
#include "rqecal/simulate.hpp"

using namespace rqecal;

namespace {

// Simulated logs, kept across benchmarks: duration in seconds -> log.
const SimLog& room_log(int seconds) {
  static std::map<int, SimLog> logs;
  auto it = logs.find(seconds);
  if (it == logs.end()) {
    SimOptions o;
    o.env = "room";
    o.duration = seconds;
    it = logs.emplace(seconds, simulate(o)).first;
  }
  return it->second;
}

enum class Setup {
  kPaper,       // the paper's sum, r = 0.15 m, no pose covariance
  kCovariance,  // the paper's sum with pose covariances (1 cm, 0.2 deg) propagated to the points
  kCalibrate,   // rqecal calibrate's default: per-point mean, taper, scan gap 20, r = 3 sqrt2 sigma
  kSparse,      // the paper's sum with r = 5 cm: ~40 pairs per point, as on a faster platform
  kCalibrateCovariance,  // kCalibrate with kCovariance's pose covariances
  kCalibratePlane,       // kCalibrate with the plane kernel (normals found once, then held)
};

CostOptions options_for(Setup setup) {
  CostOptions options;
  options.sigma = 0.05;
  options.radius = 0.15;
  if (setup == Setup::kCovariance || setup == Setup::kCalibrateCovariance) {
    options.pose_sigma_pos = 0.01;
    options.pose_sigma_rot = 0.2 * kPi / 180;
  }
  if (setup == Setup::kCalibrate || setup == Setup::kCalibrateCovariance ||
      setup == Setup::kCalibratePlane) {
    options.plane_kernel = setup == Setup::kCalibratePlane;
    options.kind = CostKind::kPointMean;
    options.taper = true;
    options.min_scan_gap = 20;
    options.radius = 3 * std::sqrt(2.0) * options.sigma;
  } else if (setup == Setup::kSparse) {
    options.radius = 0.05;
    options.sigma = options.radius / (3 * std::sqrt(2.0));
  }
  return options;
}

void run(benchmark::State& state, const std::string& backend, bool device_grid, double skin,
         Setup setup = Setup::kPaper, bool move = false, int cell_reach = 0,
         bool grid_float = false) {
  const SimLog& sim = room_log(static_cast<int>(state.range(0)));
  const LidarLog log = sim.lidar_log();
  const Trajectory trajectory = sim.trajectory();
  CostOptions options = options_for(setup);
  options.device_grid = device_grid;
  OpenClOptions opencl;
  opencl.grid_cell_reach = cell_reach;
  opencl.grid_float = grid_float;
  CostFunction cost(log, trajectory, options, make_backend(backend, opencl));
  cost.set_skin(skin);
  CostEvaluation e = cost.evaluate(sim.truth);
  Calibration moved = sim.truth;
  moved.x += 0.1;  // farther than any skin here: every evaluation rebuilds
  bool at_truth = true;
  for (auto _ : state) {
    if (move) at_truth = !at_truth;
    e = cost.evaluate(at_truth ? sim.truth : moved);
    benchmark::DoNotOptimize(e.cost);
  }
  state.counters["points"] = static_cast<double>(e.points);
  state.counters["pairs"] = static_cast<double>(e.pairs);
  state.counters["pairs_per_s"] = benchmark::Counter(static_cast<double>(e.pairs),
                                                     benchmark::Counter::kIsIterationInvariantRate);
}

// A full evaluation: projection, neighbour search, pair sum. The reference backend and the
// OpenCL pair kernel take the host's FLANN pair list; the OpenCL grid searches on the device.
void BM_Evaluate_Cpu(benchmark::State& s) { run(s, "cpu", false, 0); }
void BM_Evaluate_OpenClList(benchmark::State& s) { run(s, "opencl", false, 0); }
void BM_Evaluate_OpenClGrid(benchmark::State& s) { run(s, "opencl", true, 0); }
void BM_Evaluate_OpenClGrid_Covariance(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCovariance);
}
void BM_Evaluate_OpenClGrid_Calibrate(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCalibrate);
}
void BM_Evaluate_OpenClGrid_CalibrateCovariance(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCalibrateCovariance);
}
void BM_Evaluate_OpenClGrid_CalibratePlane(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCalibratePlane);
}
void BM_Evaluate_OpenClGrid_Sparse(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kSparse);
}
// The same in float (--precision float): the grid's pair maths in float, the sums still exact.
void BM_Evaluate_OpenClGrid_Float(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kPaper, false, 0, true);
}
void BM_Evaluate_OpenClGrid_CalibratePlaneFloat(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCalibratePlane, false, 0, true);
}
void BM_Evaluate_OpenClGrid_SparseFloat(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kSparse, false, 0, true);
}
// With a neighbour-list skin, at a fixed calibration: projection and pair sum only, as in the
// late iterations of a search when no point has moved beyond half the skin.
void BM_Reuse_Cpu(benchmark::State& s) { run(s, "cpu", false, 0.05); }
void BM_Reuse_OpenClList(benchmark::State& s) { run(s, "opencl", false, 0.05); }
// The device grid with a skin of range(1) % of the radius: kept (Reuse) or rebuilt at every
// evaluation with the larger cells the skin needs (Rebuild).
double skin_of(benchmark::State& s, Setup setup) {
  return 0.01 * static_cast<double>(s.range(1)) * options_for(setup).radius;
}
void BM_Reuse_OpenClGrid_Sparse(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kSparse), Setup::kSparse);
}
void BM_Rebuild_OpenClGrid_Sparse(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kSparse), Setup::kSparse, true);
}
void BM_Reuse_OpenClGrid_SparseFloat(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kSparse), Setup::kSparse, false, 0, true);
}
void BM_Rebuild_OpenClGrid_SparseFloat(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kSparse), Setup::kSparse, true, 0, true);
}
void BM_Reuse_OpenClGrid_Calibrate(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kCalibrate), Setup::kCalibrate);
}
void BM_Reuse_OpenClGrid_CalibratePlane(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kCalibrate), Setup::kCalibratePlane);
}
void BM_Rebuild_OpenClGrid_Calibrate(benchmark::State& s) {
  run(s, "opencl", true, skin_of(s, Setup::kCalibrate), Setup::kCalibrate, true);
}
// The device grid with cells of r / range(1) (partners within that many cells), rebuilt at every
// evaluation; the grid's own choice is the plain Evaluate row.
void BM_CellReach_OpenClGrid_Calibrate(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kCalibrate, true, static_cast<int>(s.range(1)));
}
void BM_CellReach_OpenClGrid_Sparse(benchmark::State& s) {
  run(s, "opencl", true, 0, Setup::kSparse, true, static_cast<int>(s.range(1)));
}

// The in-cache ceiling of the pair kernel: 4,000 points in a 10 cm cube, all within the radius of
// each other, so every candidate counts and the points stay in cache; the device grid's sum
// alone (the grid has one cell).
void BM_Kernel_InCache(benchmark::State& state) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(0, 0.1);
  WorldCloud cloud;
  for (int i = 0; i < 4000; ++i) {
    cloud.p_G.emplace_back(u(rng), u(rng), u(rng));
    cloud.cov.push_back({0, 0, 0, 0, 0, 0});
    cloud.scan.push_back(static_cast<std::uint32_t>(i / 100));
  }
  auto backend = make_opencl_backend();
  const KernelParams params{0.5, 0.05};
  KernelSums sums = backend->grid_sum(cloud, params);
  for (auto _ : state) {
    sums = backend->grid_sum(cloud, params);
    benchmark::DoNotOptimize(sums.pair_sum);
  }
  state.counters["pairs"] = static_cast<double>(sums.pairs);
  state.counters["pairs_per_s"] = benchmark::Counter(static_cast<double>(sums.pairs),
                                                     benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

BENCHMARK(BM_Kernel_InCache)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_Cpu)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClList)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_Covariance)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_Calibrate)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_CalibrateCovariance)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_CalibratePlane)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_Sparse)->Arg(26)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_Float)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_CalibratePlaneFloat)
    ->Arg(2)
    ->Arg(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid_SparseFloat)
    ->Arg(26)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
// The device grid's skin benchmarks on their log (seconds), at skins of 0, 10 and 25 % of the
// radius (Rebuild at 0 is the plain grid, moved every time).
const bool kSkinBenchmarksRegistered = [] {
  struct Entry {
    const char* name;
    void (*fn)(benchmark::State&);
    int seconds;
  };
  for (const Entry& e :
       {Entry{"BM_Reuse_OpenClGrid_Sparse", BM_Reuse_OpenClGrid_Sparse, 26},
        Entry{"BM_Rebuild_OpenClGrid_Sparse", BM_Rebuild_OpenClGrid_Sparse, 26},
        Entry{"BM_Reuse_OpenClGrid_SparseFloat", BM_Reuse_OpenClGrid_SparseFloat, 26},
        Entry{"BM_Rebuild_OpenClGrid_SparseFloat", BM_Rebuild_OpenClGrid_SparseFloat, 26},
        Entry{"BM_Reuse_OpenClGrid_Calibrate", BM_Reuse_OpenClGrid_Calibrate, 10},
        Entry{"BM_Reuse_OpenClGrid_CalibratePlane", BM_Reuse_OpenClGrid_CalibratePlane, 10},
        Entry{"BM_Rebuild_OpenClGrid_Calibrate", BM_Rebuild_OpenClGrid_Calibrate, 10}}) {
    benchmark::RegisterBenchmark(e.name, e.fn)
        ->ArgsProduct({{e.seconds}, {0, 10, 25}})
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
  }
  return true;
}();
BENCHMARK(BM_CellReach_OpenClGrid_Calibrate)
    ->ArgsProduct({{10}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_CellReach_OpenClGrid_Sparse)
    ->ArgsProduct({{26}, {1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK(BM_Reuse_Cpu)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Reuse_OpenClList)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
