#pragma once
// The rqecal subcommands. Each registers its flags on the app and runs when chosen.
#include <CLI/CLI.hpp>

namespace rqecal::cli {

void add_cost_command(CLI::App& app);
void add_calibrate_command(CLI::App& app);
void add_devices_command(CLI::App& app);
void add_simulate_command(CLI::App& app);
void add_sweep_command(CLI::App& app);

}  // namespace rqecal::cli
