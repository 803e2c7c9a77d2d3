// One cost evaluation per backend, on simulated room logs of growing length. Kernel compilation
// and the first upload are excluded (one evaluation before timing).
#include <benchmark/benchmark.h>

#include <map>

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

void run(benchmark::State& state, const std::string& backend, bool device_grid, double skin) {
  const SimLog& sim = room_log(static_cast<int>(state.range(0)));
  const LidarLog log = sim.lidar_log();
  const Trajectory trajectory = sim.trajectory();
  CostOptions options;
  options.sigma = 0.05;
  options.radius = 0.15;
  options.device_grid = device_grid;
  CostFunction cost(log, trajectory, options, make_backend(backend));
  cost.set_skin(skin);
  CostEvaluation e = cost.evaluate(sim.truth);
  for (auto _ : state) {
    e = cost.evaluate(sim.truth);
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
// With a neighbour-list skin, at a fixed calibration: projection and pair sum only, as in the
// late iterations of a search when no point has moved beyond half the skin.
void BM_Reuse_Cpu(benchmark::State& s) { run(s, "cpu", false, 0.05); }
void BM_Reuse_OpenClList(benchmark::State& s) { run(s, "opencl", false, 0.05); }

}  // namespace

BENCHMARK(BM_Evaluate_Cpu)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClList)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Evaluate_OpenClGrid)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Reuse_Cpu)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Reuse_OpenClList)->Arg(2)->Arg(10)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
