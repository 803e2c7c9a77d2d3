// rqecal: target-free calibration of a lidar to an egomotion sensor by minimising the Renyi
// quadratic entropy of the world point cloud.
#include <cstdio>
#include <exception>
#include <new>

#include "cli/commands.hpp"
#include "rqecal/error.hpp"

int main(int argc, char** argv) {
  CLI::App app{
      "rqecal: calibrates a 2D lidar to an egomotion sensor (x, y, z, roll, pitch, yaw, scale, "
      "time offset) by making the world point cloud as crisp as possible.\n"
      "Units: metres, degrees, seconds; scale in metres per egomotion unit."};
  app.require_subcommand(1);
  app.set_help_all_flag("--help-all", "Show the help of every subcommand");
  rqecal::cli::add_cost_command(app);
  rqecal::cli::add_calibrate_command(app);
  rqecal::cli::add_simulate_command(app);
  rqecal::cli::add_sweep_command(app);
  rqecal::cli::add_devices_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const rqecal::Error& e) {
    std::fprintf(stderr, "rqecal: error: %s\n", e.what());
    return 1;
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr,
                 "rqecal: error: out of memory: the log holds more returns or point pairs than "
                 "fit here (keep fewer returns with --thin, or a smaller --radius)\n");
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rqecal: unexpected error: %s\n", e.what());
    return 2;
  }
  return 0;
}
