// The rqecal executable: exit codes, messages on stderr, no output file on failure.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>

#include "rqecal/io.hpp"
#include "rqecal/trajectory.hpp"

namespace {

struct CliRun {
  int code = -1;
  std::string output;  // stdout and stderr
};

CliRun run_with_env(const std::string& env, const std::string& args) {
  const std::string command = env + " " + std::string(RQECAL_CLI) + " " + args + " 2>&1";
  CliRun r;
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return r;
  std::array<char, 4096> buf;
  std::size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), pipe)) > 0) r.output.append(buf.data(), n);
  const int status = pclose(pipe);
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return r;
}

CliRun run(const std::string& args) { return run_with_env("", args); }

// A per-test prefix for temporary files: ctest runs the tests as parallel processes, and two
// tests writing one path raced (a reader saw the other's truncated file).
std::string test_prefix() {
  return std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()) + "_";
}

std::string temp(const std::string& name, const std::string& text) {
  const std::string path = ::testing::TempDir() + "/" + test_prefix() + "rqecal_cli_" + name;
  std::ofstream(path, std::ios::binary) << text;
  return path;
}

bool exists(const std::string& path) { return std::ifstream(path).good(); }

const std::string kPoses = "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 2 0 0 0 0 0 1\n";
const std::string kScans =
    "0.5 -1 0.1 0.1 30 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1\n"
    "1.5 -1 0.1 0.1 30 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1\n";

// A calibrate of the tiny kPoses / kScans log: the paper's sum (two scans leave no pair 20 scans
// apart), three evaluations.
std::string quick_calibrate(const std::string& poses, const std::string& scans) {
  return "calibrate --poses " + poses + " --scans " + scans +
         " --init 0,0,0,0,0,0 --radius 0.3 --cost paper --smooth-poses 0 --schedule none "
         "--refine none --max-evals 3 --quiet";
}

}  // namespace

TEST(Cli, HelpOnEverySubcommand) {
  for (const char* sub : {"", "cost", "calibrate", "simulate", "devices"}) {
    const CliRun r = run(std::string(sub) + " --help");
    EXPECT_EQ(r.code, 0) << sub;
    EXPECT_NE(r.output.find("Usage"), std::string::npos) << sub;
  }
}

TEST(Cli, CostPrintsJsonWithTheDocumentedFields) {
  const std::string poses = temp("p.txt", kPoses), scans = temp("s.txt", kScans);
  const CliRun r = run("cost --poses " + poses + " --scans " + scans +
                       " --calib 0,0,0,0,0,0,1 --radius 0.3 --backend cpu --json");
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* key :
       {"\"points\"", "\"pairs\"", "\"sum\"", "\"cost\"", "\"entropy\"", "\"seconds\"",
        "\"first_seconds\"", "\"evaluations\"", "\"backend\"", "\"device\""}) {
    EXPECT_NE(r.output.find(key), std::string::npos) << key;
  }
}

TEST(Cli, CostEvaluatesOnceUnlessRepeated) {
  const std::string poses = temp("p_repeat.txt", kPoses), scans = temp("s_repeat.txt", kScans);
  const std::string base =
      "cost --poses " + poses + " --scans " + scans + " --calib 0,0,0,0,0,0,1 --radius 0.3 --json";
  const CliRun once = run(base), thrice = run(base + " --repeat 3");
  ASSERT_EQ(once.code, 0) << once.output;
  ASSERT_EQ(thrice.code, 0) << thrice.output;
  const nlohmann::json a = nlohmann::json::parse(once.output),
                       b = nlohmann::json::parse(thrice.output);
  EXPECT_EQ(a["evaluations"], 1);
  EXPECT_EQ(a["first_seconds"], a["seconds"]);  // one evaluation: the cold one is reported
  EXPECT_EQ(b["evaluations"], 3);
  EXPECT_EQ(a["cost"].get<double>(), b["cost"].get<double>());  // the same bits every time
  const CliRun none = run(base + " --repeat 0");
  EXPECT_NE(none.code, 0);
  EXPECT_NE(none.output.find("--repeat"), std::string::npos) << none.output;
}

TEST(Cli, CalibrateWarnsWhereThePosesDoNotTurn) {
  // kPoses moves along x without turning: x, y and z cannot be told from the cloud.
  const std::string poses = temp("p_still.txt", kPoses), scans = temp("s_still.txt", kScans);
  const std::string out = ::testing::TempDir() + "/rqecal_cli_still.json";
  const std::string base = quick_calibrate(poses, scans) + " --out " + out;
  CliRun r = run(base);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: the poses turn by at most 0 deg"), std::string::npos)
      << r.output;
  {
    std::ifstream f(out);
    const nlohmann::json j = nlohmann::json::parse(f);
    ASSERT_EQ(j["warnings"].size(), 1u);
    EXPECT_NE(j["warnings"][0].get<std::string>().find("x, y and z"), std::string::npos);
  }
  r = run(base + " --fix x,y,z");  // held: nothing to warn of
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(r.output.find("warning"), std::string::npos) << r.output;
  std::ifstream f(out);
  EXPECT_TRUE(nlohmann::json::parse(f)["warnings"].empty());
}

// The device's exact sums round each term to 2^-40 of the kernel's peak: covariances so wide that
// every term rounds to 0 are refused with the flags named, not summed to an infinite entropy.
TEST(Cli, CostRefusesTermsBelowTheExactSumsResolution) {
  const std::string poses = temp("p_wide.txt", kPoses), scans = temp("s_wide.txt", kScans);
  const std::string base = "cost --poses " + poses + " --scans " + scans +
                           " --calib 0,0,0,0,0,0,1 --radius 0.3 --pose-sigma-pos 1000";
  CliRun r = run(base);
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find("the Gaussian terms are too small"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--pose-sigma-pos"), std::string::npos) << r.output;
  r = run(base + " --backend cpu --json");  // double sums: small, finite, as they are
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_GT(nlohmann::json::parse(r.output)["sum"].get<double>(), 0);
}

TEST(Cli, CalibrateRefusesAParameterBothFixedAndEstimated) {
  const std::string poses = temp("p_both.txt", kPoses), scans = temp("s_both.txt", kScans);
  const std::string base = quick_calibrate(poses, scans);
  CliRun r = run(base + " --estimate scale --fix scale");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--fix scale contradicts --estimate scale"), std::string::npos)
      << r.output;
  r = run(base + " --fix scale");  // the default --estimate scale gives way to --fix
  EXPECT_EQ(r.code, 0) << r.output;
}

TEST(Cli, ThinKeepsEveryKthReturn) {
  const std::string poses = temp("p3.txt", kPoses), scans = temp("s3.txt", kScans);
  const std::string base = "cost --poses " + poses + " --scans " + scans +
                           " --calib 0,0,0,0,0,0,1 --radius 0.3 --backend cpu --json";
  const CliRun all = run(base), half = run(base + " --thin 2");
  ASSERT_EQ(all.code, 0) << all.output;
  ASSERT_EQ(half.code, 0) << half.output;
  EXPECT_NE(all.output.find("\"points\": 38"), std::string::npos) << all.output;    // 2 x 19
  EXPECT_NE(half.output.find("\"points\": 20"), std::string::npos) << half.output;  // 2 x 10
  EXPECT_NE(run(base + " --thin auto").output.find("\"points\": 38"), std::string::npos);
  for (const char* bad : {"0", "2.5", "-1", "x"}) {
    const CliRun r = run(base + " --thin " + bad);
    EXPECT_NE(r.code, 0) << bad;
    EXPECT_NE(r.output.find("--thin: expected auto or a whole number"), std::string::npos) << bad;
  }
}

TEST(Cli, BadInputFailsWithFileLineAndNoOutput) {
  const std::string good_poses = temp("gp.txt", kPoses), good_scans = temp("gs.txt", kScans);
  const std::string late = temp("late.txt", "100 -1 0.1 0.1 30 1 1 1\n");
  const std::string out = ::testing::TempDir() + "/rqecal_cli_out.json";
  std::remove(out.c_str());
  struct Case {
    std::string poses, scans, init, expect;
  };
  const std::vector<Case> cases = {
      {"/nonexistent/poses.txt", good_scans, "0,0,0,0,0,0",
       "cannot open poses file (No such file or directory)"},
      {temp("e.txt", ""), good_scans, "0,0,0,0,0,0", "empty poses file"},
      {temp("nn.txt", "0 0 0 0 0 0 0 1\n1 1 0 zz 0 0 0 1\n"), good_scans, "0,0,0,0,0,0",
       "rqecal_cli_nn.txt:2: field 4 (tz): 'zz' is not a number"},
      {temp("few.txt", "0 0 0 0\n"), good_scans, "0,0,0,0,0,0", ":1: expected 8 fields"},
      {temp("inc.txt", "1 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n"), good_scans, "0,0,0,0,0,0",
       ":2: timestamp"},
      {temp("q0.txt", "0 0 0 0 0 0 0 0\n"), good_scans, "0,0,0,0,0,0", ":1: zero quaternion"},
      {temp("qn.txt", "0 0 0 0 0 0 0 3\n"), good_scans, "0,0,0,0,0,0", "far from 1"},
      {temp("ts.txt", "inf 0 0 0 0 0 0 1\n"), good_scans, "0,0,0,0,0,0", "not finite"},
      {good_poses, late, "0,0,0,0,0,0",
       "rqecal_cli_gp.txt: the poses' time span (0.000000 to 2.000000 s; time offset 0 s) "
       "overlaps no scan of " +
           late + " (100.000000 to 100.000000 s)"},
      {good_poses, temp("nr.txt", "0.5 -1 0.1 0.1 30 nan inf 0.01\n"), "0,0,0,0,0,0",
       "no valid range"},
      {good_poses, temp("nmax.txt", "0.5 -1 0.1 0.1 nan 1 1\n"), "0,0,0,0,0,0",
       ":1: field 5 (range_max) is not a number"},
      {good_poses, temp("cut.txt", kScans + "1.9 -1 0.1 0.1 30 1 1 1\n"), "0,0,0,0,0,0",
       ":3: the last scan has 3 beams where the one before (line 2) has 19 at the same angles"},
      {good_poses,
       temp("bin.txt", std::string("\x7f"
                                   "ELF\x02\x01\x01\0\0",
                                   9)),
       "0,0,0,0,0,0", ":1: binary"},
      {good_poses, good_scans, "0,0,zero,0,0,0", "--init: z 'zero' is not a finite number"},
      {good_poses, good_scans, "0,0,0,0,0", "--init: expected 6 or 7"},
      {good_poses, good_scans, "0,0,0,0,0,0,-1", "scale must be positive"},
  };
  for (const Case& c : cases) {
    const CliRun r = run("calibrate --quiet --backend cpu --poses " + c.poses + " --scans " +
                         c.scans + " --init " + c.init + " --out " + out);
    EXPECT_NE(r.code, 0) << r.output;
    EXPECT_LT(r.code, 128) << "crashed: " << r.output;
    EXPECT_NE(r.output.find(c.expect), std::string::npos)
        << "expected '" << c.expect << "' in: " << r.output;
    EXPECT_FALSE(exists(out)) << c.expect;
  }
}

// --motion-rotation-deg scales the platform's roll and pitch (the same trajectory shape), is
// recorded in truth.json, and is refused beyond 45 degrees with the flag named.
TEST(Cli, SimulateTakesTheMotionAmplitude) {
  const auto tilt_range = [](const std::string& dir) {
    return rqecal::largest_turn(rqecal::load_tum_poses(dir + "/poses.txt"));
  };
  const std::string base = ::testing::TempDir() + "/rqecal_cli_motion";
  const std::string flags =
      "simulate --env room --seed 4 --duration 4 --beam-deg 4 "
      "--pose-noise-pos 0 --pose-noise-rot-deg 0 --out ";
  CliRun r = run(flags + base + "15");
  ASSERT_EQ(r.code, 0) << r.output;
  r = run(flags + base + "30 --motion-rotation-deg 30");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_GT(tilt_range(base + "30"), 1.5 * tilt_range(base + "15"));
  std::ifstream truth(base + "30/truth.json");
  EXPECT_DOUBLE_EQ(nlohmann::json::parse(truth)["motion"]["rotation_deg"].get<double>(), 30);
  r = run(flags + base + "50 --motion-rotation-deg 50");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--motion-rotation-deg"), std::string::npos) << r.output;
  EXPECT_FALSE(exists(base + "50/poses.txt"));
}

TEST(Cli, CalibrateRefinesOnPlanes) {
  const std::string dir = ::testing::TempDir() + "/rqecal_cli_refine";
  CliRun r = run("simulate --env plane_city --seed 3 --duration 6 --beam-deg 1 --out " + dir);
  ASSERT_EQ(r.code, 0) << r.output;
  std::ifstream truth_file(dir + "/truth.json");
  const nlohmann::json truth = nlohmann::json::parse(truth_file)["calibration"];
  const std::string input = " --poses " + dir + "/poses.txt --scans " + dir + "/scans.txt" +
                            " --init 0.15,-0.1,0.25,-3,2,10,1.1 --quiet --out " + dir +
                            "/calib.json";
  std::remove((dir + "/calib.json").c_str());  // from an earlier run
  // Refused flags: the error names what is wrong, and nothing is written.
  const std::pair<const char*, const char*> refused[] = {
      {" --refine planes --smooth-poses 0", "--refine planes needs --smooth-poses"},
      {" --refine-grids 0", "--refine-grids"},
      {" --refine-flatness 0", "--refine-flatness"},
      {" --refine-trim -1", "--refine-trim"},
      {" --refine-rounds 0", "--refine-rounds"}};
  for (const auto& [flags, message] : refused) {
    r = run("calibrate" + input + flags);
    EXPECT_NE(r.code, 0) << flags;
    EXPECT_NE(r.output.find(message), std::string::npos) << r.output;
    EXPECT_FALSE(exists(dir + "/calib.json")) << flags;
  }
  r = run("calibrate" + input + " --refine auto --smooth-poses 0 --schedule none --max-evals 3");
  ASSERT_EQ(r.code, 0) << r.output;  // auto: no smoothing, no refinement
  {
    std::ifstream f(dir + "/calib.json");
    const nlohmann::json j = nlohmann::json::parse(f);
    EXPECT_EQ(j["refinement"]["method"], "none");
    EXPECT_EQ(j["refinement"]["requested"], "auto");
    EXPECT_EQ(j["restarts"], 2);  // --restarts auto: the search's result is the answer
    EXPECT_EQ(j["xtol"], 0.01);   // --xtol auto likewise
  }
  // No patch is flat within 1 mm under 50 mm range noise: auto keeps the search's result, and
  // hints at a fuller search where the search stopped early, whether by auto or by hand.
  const std::string unrefined =
      input + " --refine auto --refine-flatness 0.001 --schedule none --max-evals 3";
  r = run("calibrate" + unrefined + " --restarts 0 --xtol 0.01");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("not refined: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("--restarts 2 --xtol 0.01 may take z nearer"), std::string::npos)
      << r.output;
  r = run("calibrate" + unrefined + " --restarts 2 --xtol 0.01");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("not refined: "), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("may take z nearer"), std::string::npos) << r.output;
  r = run("calibrate" + input + " --refine planes");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("refined on"), std::string::npos) << r.output;
  std::ifstream out(dir + "/calib.json");
  const nlohmann::json j = nlohmann::json::parse(out);
  const nlohmann::json& refinement = j["refinement"];
  EXPECT_EQ(refinement["method"], "planes");
  EXPECT_EQ(j["restarts"], 0);  // --restarts auto: the refinement moves the result past them
  EXPECT_EQ(j["xtol"], 0.05);   // --xtol auto: the coarse stages' tolerance
  EXPECT_EQ(refinement["voxel_grids"], 1);
  EXPECT_EQ(refinement["patch_size_m"], 1.0);
  EXPECT_EQ(refinement["patch_flatness_m"], 0.04);
  EXPECT_EQ(refinement["patch_trim"], 0.0);
  EXPECT_EQ(refinement["first_round_flatness_m"], 0.04);
  EXPECT_EQ(refinement["association_rounds"], 2);
  EXPECT_GT(refinement["patches"].get<int>(), 100);
  EXPECT_GT(refinement["returns_on_patches"].get<double>(),
            0.5 * refinement["returns"].get<double>());
  EXPECT_NEAR(refinement["range_noise_m"].get<double>(), 0.05, 0.01);
  EXPECT_NE(refinement["before"]["z"], j["calibration"]["z"]);
  // A short log: the refined answer near the truth, not at the paper's accuracy.
  for (const char* k : {"x", "y", "z"}) {
    EXPECT_NEAR(j["calibration"][k].get<double>(), truth[k].get<double>(), 0.03) << k;
  }
  for (const char* k : {"roll", "pitch", "yaw"}) {
    EXPECT_NEAR(j["calibration"][k].get<double>(), truth[k].get<double>(), 0.5) << k;
  }
}

TEST(Cli, SweepWritesCsvAndPng) {
  const std::string dir = ::testing::TempDir() + "/rqecal_cli_sweep";
  CliRun r = run("simulate --env room --seed 2 --duration 1 --beam-deg 2 --out " + dir);
  ASSERT_EQ(r.code, 0) << r.output;
  r = run("sweep --poses " + dir + "/poses.txt --scans " + dir + "/scans.txt --calib " +
          "0.1,-0.05,0.2,2,-3,5,1 --radius 0.15 --steps 5 --params x,yaw,scale --out " + dir);
  ASSERT_EQ(r.code, 0) << r.output;
  std::ifstream csv(dir + "/sweep.csv");
  std::string line;
  int rows = 0;
  std::getline(csv, line);
  EXPECT_EQ(line, "parameter,offset,offset_display,unit,cost,pairs");
  while (std::getline(csv, line)) ++rows;
  EXPECT_EQ(rows, 15);  // 3 parameters x 5 steps
  std::ifstream png(dir + "/sweep.png", std::ios::binary);
  char magic[8] = {};
  png.read(magic, 8);
  EXPECT_EQ(std::string(magic, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_NE(r.output.find("yaw         minimum at"), std::string::npos) << r.output;
}

// The same bits whatever the number of PoCL threads, and on every run: the paper's sum, and the
// per-point mean, whose partners' ends are added by atomics in whatever order the threads run.
TEST(Cli, CostIsBitReproducibleAcrossThreadCounts) {
  const std::string ex = std::string(RQECAL_EXAMPLES) + "/room";
  auto cost_line = [](const std::string& out) {
    const auto at = out.find("\"cost\"");
    return at == std::string::npos ? std::string("missing")
                                   : out.substr(at, out.find('\n', at) - at);
  };
  for (const char* cost : {"paper", "point-mean"}) {
    SCOPED_TRACE(cost);
    const std::string args = "cost --poses " + ex + "/poses.txt --scans " + ex +
                             "/scans.txt --calib 0.12,-0.03,0.22,3,-2,6,1 --radius 0.15 --json " +
                             "--cost " + cost;
    const CliRun one = run_with_env("POCL_MAX_PTHREAD_COUNT=1", args);
    const CliRun two = run_with_env("POCL_MAX_PTHREAD_COUNT=2", args);
    const CliRun again = run_with_env("POCL_MAX_PTHREAD_COUNT=2", args);
    ASSERT_EQ(one.code, 0) << one.output;
    EXPECT_EQ(cost_line(one.output), cost_line(two.output));
    EXPECT_EQ(cost_line(two.output), cost_line(again.output));
    EXPECT_NE(cost_line(one.output), "missing");
  }
}

// --precision float on the example: its cost a few 1e-8 relative from double's, and its own
// bits on every run.
TEST(Cli, FloatPrecisionIsCloseToDoubleAndReproducible) {
  const std::string ex = std::string(RQECAL_EXAMPLES) + "/room";
  const std::string args = "cost --poses " + ex + "/poses.txt --scans " + ex +
                           "/scans.txt --calib 0.12,-0.03,0.22,3,-2,6,1 --radius 0.15 --json";
  const auto cost_of = [](const CliRun& r) {
    return nlohmann::json::parse(r.output.substr(r.output.find('{')));
  };
  const CliRun in_double = run(args), in_float = run(args + " --precision float"),
               again = run(args + " --precision float");
  ASSERT_EQ(in_double.code, 0) << in_double.output;
  ASSERT_EQ(in_float.code, 0) << in_float.output;
  const nlohmann::json d = cost_of(in_double), f = cost_of(in_float);
  EXPECT_EQ(f["precision"], "float");
  EXPECT_EQ(d["precision"], "double");
  const double cost = d["cost"];
  EXPECT_NEAR(f["cost"].get<double>(), cost, 1e-6 * std::abs(cost));
  EXPECT_EQ(cost_of(again)["cost"].get<double>(), f["cost"].get<double>());
}

TEST(Cli, UnknownOptionsAndNamesAreRejected) {
  const std::string poses = temp("p2.txt", kPoses), scans = temp("s2.txt", kScans);
  const std::string base = "calibrate --quiet --backend cpu --poses " + poses + " --scans " +
                           scans + " --init 0,0,0,0,0,0 ";
  CliRun r = run(base + "--estimate speed");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--estimate: unknown parameter 'speed'"), std::string::npos);
  r = run(base + "--fix x,y,z,roll,pitch,yaw,scale");  // the scale is free by default
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("no free parameter"), std::string::npos);
  r = run(base + "--estimate none --fix x,y,z,roll,pitch,yaw");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("no free parameter"), std::string::npos);
  r = run("cost --poses " + poses + " --scans " + scans + " --calib 0,0,0,0,0,0,1 --backend gpu");
  EXPECT_NE(r.code, 0);
  r = run(base + "--out /nonexistent/dir/calib.json");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("cannot write the output"), std::string::npos) << r.output;
  for (const char* schedule : {"0.2", "0.2:0.6x", "0.2:0.6:2.5", "0.2:-1", "0.2:0.6:0", "a:b"}) {
    r = run(base + "--schedule " + schedule);
    EXPECT_NE(r.code, 0) << schedule;
    EXPECT_NE(r.output.find("--schedule: expected sigma:radius[:stride]"), std::string::npos)
        << schedule << ": " << r.output;
  }
  for (const char* xtol : {"0", "-0.01", "nan"}) {
    r = run(base + "--xtol " + xtol);
    EXPECT_NE(r.code, 0) << xtol;
    EXPECT_LT(r.code, 128) << "crashed: " << r.output;
    EXPECT_NE(r.output.find("--xtol: expected auto or a positive fraction"), std::string::npos)
        << xtol << ": " << r.output;
  }
  for (const char* rounds : {"-1", "1.5", "x", "101"}) {
    r = run(base + "--restarts " + rounds);
    EXPECT_NE(r.code, 0) << rounds;
    EXPECT_NE(r.output.find("--restarts: expected auto or a whole number"), std::string::npos)
        << rounds << ": " << r.output;
    r = run(base + "--correct-poses " + rounds);
    EXPECT_NE(r.code, 0) << rounds;
    EXPECT_NE(r.output.find("--correct-poses: expected auto or a whole number"), std::string::npos)
        << rounds << ": " << r.output;
  }
  for (const char* option : {"--coarse-kernel plain", "--kernel planar", "--plane-softness 0.5",
                             "--plane-normal-radius -0.1", "--plane-normal-radius wide",
                             "--precision single", "--precision float"}) {  // float: not on cpu
    r = run(base + option);
    EXPECT_NE(r.code, 0) << option;
    EXPECT_LT(r.code, 128) << "crashed: " << r.output;
    EXPECT_NE(r.output.find(std::string(option).substr(0, std::string(option).find(' '))),
              std::string::npos)
        << option << ": " << r.output;
  }
  r = run("cost --poses " + poses + " --scans " + scans +
          " --calib 0,0,0,0,0,0,1 --precision auto");  // calibrate's only
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--precision"), std::string::npos) << r.output;
  r = run("frobnicate");
  EXPECT_NE(r.code, 0);
}

// Values far outside what any log holds end in a message, never in a crash, a hang or output.
TEST(Cli, ExtremeValuesAreRefusedNotCrashedOn) {
  const std::string poses = temp("p3.txt", kPoses), scans = temp("s3.txt", kScans);
  const std::string files = " --poses " + poses + " --scans " + scans;
  for (const char* backend : {"--backend cpu", "--neighbours flann"}) {
    const CliRun r = run("cost" + files + " --calib 1e308,0,0,0,0,0,1 " + backend);
    EXPECT_NE(r.code, 0) << backend;
    EXPECT_LT(r.code, 128) << "crashed: " << r.output;
    EXPECT_NE(r.output.find("puts returns more than 1e+09 m from the origin"), std::string::npos)
        << r.output;
  }
  const std::string base = "calibrate --quiet --backend cpu" + files + " --init 0,0,0,0,0,0 ";
  const std::pair<const char*, const char*> refused[] = {
      {"--smooth-poses nan", "--smooth-poses"},
      {"--smooth-ranges-deg inf", "--smooth-ranges-deg"},
      {"--skin -1", "--skin"},
      {"--skin nan", "--skin"},
      {"--sigma 1e-300", "sigma must be from 1e-06 to 10000 m, got 1e-300"},
      {"--sigma 1e300", "sigma must be from"},
      {"--radius 1e300", "radius must be positive and at most"},
      {"--pose-sigma-pos inf", "pose_sigma_pos must be finite and >= 0"},
      {"--out ''", "--out: expected a name, got none"},
  };
  for (const auto& [option, expect] : refused) {
    const CliRun r = run(base + option);
    EXPECT_NE(r.code, 0) << option;
    EXPECT_LT(r.code, 128) << "crashed: " << r.output;
    EXPECT_NE(r.output.find(expect), std::string::npos) << option << ": " << r.output;
  }
  const std::pair<const char*, const char*> calibrations[] = {
      {"0x1p3,0,0,0,0,0,1", "x '0x1p3' is not a finite number"},  // decimal only
      {"0,0,0,0,0,0,1e-300", "--calib: scale must be from 1e-06 to 1e+06"},
      {"0,0,0,1e300,0,0,1", "--calib: roll '1e300' is more than a turn"},
      {"0,0,0,0,0,0,1,", "--calib: expected 7 comma-separated numbers"},  // a trailing comma
  };
  CliRun r;
  for (const auto& [calib, expect] : calibrations) {
    r = run("cost --backend cpu" + files + " --calib " + calib);
    EXPECT_NE(r.code, 0) << calib;
    EXPECT_NE(r.output.find(expect), std::string::npos) << calib << ": " << r.output;
  }
  // An output that names a directory is refused before the search (no progress line), not
  // after it.
  r = run("calibrate --backend cpu" + files + " --init 0,0,0,0,0,0 --out " + ::testing::TempDir());
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("is a directory"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("evaluation"), std::string::npos) << r.output;
  // So is a sweep's folder that is a file.
  r = run("sweep" + files + " --calib 0,0,0,0,0,0,1 --out " + poses);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("is a file; expected a folder"), std::string::npos) << r.output;
  // sweep makes its folder only when it has something to write in it.
  const std::string folder = ::testing::TempDir() + "/rqecal_cli_sweep_refused";
  std::remove(folder.c_str());
  r = run("sweep --poses " + temp("bad.txt", "0 1 2\n") + " --scans " + scans +
          " --calib 0,0,0,0,0,0,1 --out " + folder);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("expected 8 fields"), std::string::npos) << r.output;
  EXPECT_FALSE(exists(folder));
  // A simulation too long to hold, or its clocks further apart than it lasts, is refused at
  // once.
  r = run("simulate --env room --duration 1e5 --out " + folder);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("a log may hold"), std::string::npos) << r.output;
  r = run("simulate --env room --duration 0.01 --out " + folder);  // less than 2 scans
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("2 or more scans"), std::string::npos) << r.output;
  r = run("simulate --env room --duration 2 --beam-deg 200 --fov-deg 240 --out " + folder);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("at most half the field of view"), std::string::npos) << r.output;
  r = run("sweep --poses " + poses + " --scans " + scans +
          " --calib 0,0,0,0,0,0,1 --steps 1000000 --out " + folder);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("steps must be from 2 to 10000"), std::string::npos) << r.output;
  r = run("simulate --env room --duration 2 --time-offset 1e300 --out " + folder);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("time offset must be within +-100 s"), std::string::npos) << r.output;
  EXPECT_FALSE(exists(folder));
}

// --precision auto takes float for the bundled room (far under a float grid's 1 km) and double
// where the float grid is not there to take (the cpu backend).
TEST(Cli, AutoPrecisionTakesFloatWhereTheCloudFits) {
  const std::string ex = std::string(RQECAL_EXAMPLES) + "/room";
  const std::string out = ::testing::TempDir() + "/rqecal_cli_auto.json";
  const std::string args = "calibrate --quiet --poses " + ex + "/poses.txt --scans " + ex +
                           "/scans.txt --init 0.12,-0.03,0.22,3,-2,6 --schedule none "
                           "--correct-poses 0 --max-evals 5 --precision auto --out " +
                           out;
  for (const char* backend : {"opencl", "cpu"}) {
    const CliRun r = run(args + " --backend " + backend);
    ASSERT_EQ(r.code, 0) << r.output;
    std::ifstream f(out);
    const nlohmann::json j = nlohmann::json::parse(f);
    EXPECT_EQ(j["precision_requested"], "auto");
    EXPECT_EQ(j["precision"], std::string(backend) == "cpu" ? "double" : "float") << backend;
  }
}

// --plane-normal-radius auto (the default): twice the final radius where the white rotation
// noise that smoothing takes away is under the threshold (the example's 0.1 deg, or poses not
// smoothed), the kernel's own radius under the paper's 1 deg; a number is taken as it is.
TEST(Cli, AutoNormalRadiusFollowsTheWhiteRotationNoise) {
  const std::string noisy = ::testing::TempDir() + "/rqecal_cli_noisy";
  CliRun r =
      run("simulate --env room --seed 3 --duration 2 --beam-deg 2 --pose-noise-rot-deg 1 "
          "--out " +
          noisy);
  ASSERT_EQ(r.code, 0) << r.output;
  const std::string ex = std::string(RQECAL_EXAMPLES) + "/room";
  const std::string out = ::testing::TempDir() + "/rqecal_cli_normals.json";
  const struct {
    std::string log, flags;
    double radii;  // the normals' radius in final radii
    double white_deg_low, white_deg_high;
  } cases[] = {{ex, "", 2, 0.05, 0.2},
               {ex, " --smooth-poses 0", 2, 0, 0},
               {ex, " --plane-normal-radius 0.3", 0.3 / (3 * std::sqrt(2.0) * 0.05), 0.05, 0.2},
               {noisy, "", 1, 0.8, 1.2}};
  for (const auto& c : cases) {
    SCOPED_TRACE(c.log + c.flags);
    r = run("calibrate --quiet --poses " + c.log + "/poses.txt --scans " + c.log +
            "/scans.txt --init 0.12,-0.03,0.22,3,-2,6 --schedule none --correct-poses 0 "
            "--max-evals 3 --out " +
            out + c.flags);
    ASSERT_EQ(r.code, 0) << r.output;
    std::ifstream f(out);
    const nlohmann::json j = nlohmann::json::parse(f);
    EXPECT_NEAR(j["plane_normal_radius"].get<double>(), c.radii * j["radius"].get<double>(), 1e-12);
    const double white = j["pose_correction"]["white_rotation_noise_deg"].get<double>();
    EXPECT_GE(white, c.white_deg_low);
    EXPECT_LE(white, c.white_deg_high);
  }
}

// The bundled example in another world frame (turned 73 degrees and moved 5.4e6 m, as a GNSS
// frame) and on another clock (Unix time) is the same log up to rounding, so `rqecal calibrate`
// must end at the same calibration. Before the partner floor it did not: z 26 mm apart, the
// search stopping in steps of the per-point mean that the rounding chose (docs/cost.md, "The
// point-mean's steps"). It runs the default precision, float here: the grid's coordinates are
// relative to its corner, so the frame's 5.4e6 m cost it nothing.
TEST(Cli, CalibrateIgnoresTheWorldFrameAndTheClock) {
  const std::string ex = std::string(RQECAL_EXAMPLES) + "/room";
  const double t0 = 1.7e9;
  const Eigen::Quaterniond turn(Eigen::AngleAxisd(73 * M_PI / 180, Eigen::Vector3d::UnitZ()));
  const Eigen::Vector3d shift(4.5e5, 5.4e6, 250);
  std::string poses, scans;
  char buf[256];
  const rqecal::Trajectory bundled = rqecal::load_tum_poses(ex + "/poses.txt");
  for (const rqecal::Pose& p : bundled.poses()) {
    const Eigen::Vector3d t = turn * p.t_G_C + shift;
    const Eigen::Quaterniond q = (turn * p.q_G_C).normalized();
    std::snprintf(buf, sizeof buf, "%.9f %.9f %.9f %.9f %.12f %.12f %.12f %.12f\n", p.stamp + t0,
                  t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w());
    poses += buf;
  }
  std::ifstream in(ex + "/scans.txt");
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    const std::size_t space = line.find(' ');
    std::snprintf(buf, sizeof buf, "%.9f", std::stod(line.substr(0, space)) + t0);
    scans += buf + line.substr(space) + "\n";
  }
  const std::string init = " --init " + [&] {
    std::ifstream f(ex + "/init.txt");
    std::string s;
    std::getline(f, s);
    return s;
  }();
  const std::string moved =
      " --poses " + temp("moved_poses.txt", poses) + " --scans " + temp("later_scans.txt", scans);
  const std::string as_bundled = " --poses " + ex + "/poses.txt --scans " + ex + "/scans.txt";
  const auto calibrate = [&](const std::string& input, const std::string& flags) {
    const std::string out = ::testing::TempDir() + "/rqecal_cli_frame.json";
    const CliRun r = run("calibrate --quiet" + input + init + flags + " --out " + out);
    EXPECT_EQ(r.code, 0) << r.output;
    std::ifstream f(out);
    return nlohmann::json::parse(f);
  };
  // {kernel flags, mm, degrees, scale}. The isotropic kernel: the same answer to rounding (before
  // the partner floor z was 26 mm and pitch 0.055 deg apart). The plane kernel's normals are
  // found where the final stage starts, which moves with the rounding too, so its answer does,
  // by far less than its error: 0.87 mm and 0.033 deg apart in double (docs/cost.md, "The plane
  // kernel"). The plane refinement after them (the default) keeps either's agreement: its voxels
  // follow the first scan's pose and its positions are taken from their mean. The default
  // precision is float (auto, as the room fits in 1 km); double is run once too, with the plane
  // kernel, so that both arithmetics are held to the frame.
  const struct {
    const char *flags, *name, *precision_requested, *precision;
    double mm, deg, scale;
  } kernels[] = {{" --kernel isotropic", "isotropic", "auto", "float", 0.5, 0.01, 1e-4},
                 {"", "plane", "auto", "float", 2, 0.06, 2e-4},
                 {" --precision double", "plane", "double", "double", 2, 0.06, 2e-4}};
  for (const auto& kernel : kernels) {
    SCOPED_TRACE(kernel.flags);
    const nlohmann::json a = calibrate(as_bundled, kernel.flags);
    EXPECT_TRUE(a["warnings"].empty()) << a["warnings"];  // the room turns in every axis
    EXPECT_EQ(a["kernel"], kernel.name);
    EXPECT_EQ(a["coarse_kernel"], "isotropic");
    EXPECT_EQ(a["precision_requested"], kernel.precision_requested);
    EXPECT_EQ(a["precision"], kernel.precision);
    const nlohmann::json ca = a["calibration"], cb = calibrate(moved, kernel.flags)["calibration"];
    for (const char* k : {"x", "y", "z"}) {
      EXPECT_NEAR(ca[k].get<double>(), cb[k].get<double>(), kernel.mm * 1e-3) << k;
    }
    for (const char* k : {"roll", "pitch", "yaw"}) {
      EXPECT_NEAR(ca[k].get<double>(), cb[k].get<double>(), kernel.deg) << k << " (degrees)";
    }
    EXPECT_NEAR(ca["scale"].get<double>(), cb["scale"].get<double>(), kernel.scale);
  }
}
