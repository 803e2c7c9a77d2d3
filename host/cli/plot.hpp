#pragma once
// Plots through gnuplot (Debian's gnuplot-nox), run as a child process.
#include <string>
#include <vector>

namespace rqecal::cli {

// Throws rqecal::Error naming the package when gnuplot cannot be run.
void require_gnuplot();

// One panel per parameter in `params` (names as in the CSV's first column), cost against the
// offset; writes `png_path` atomically.
void plot_sweep(const std::string& csv_path, const std::string& png_path, const std::string& title,
                const std::vector<std::string>& params);

}  // namespace rqecal::cli
