#include "cli/plot.hpp"

#include <cstdio>
#include <cstdlib>
#include <map>

#include "rqecal/error.hpp"
#include "rqecal/io.hpp"

namespace rqecal::cli {

void require_gnuplot() {
  if (std::system("gnuplot --version > /dev/null 2>&1") != 0) {
    throw Error("gnuplot is needed for the plot: apt-get install gnuplot-nox");
  }
}

void plot_sweep(const std::string& csv_path, const std::string& png_path, const std::string& title,
                const std::vector<std::string>& params) {
  static const std::map<std::string, std::string> kLabels = {
      {"x", "x offset, mm"},          {"y", "y offset, mm"},
      {"z", "z offset, mm"},          {"roll", "roll offset, deg"},
      {"pitch", "pitch offset, deg"}, {"yaw", "yaw offset, deg"},
      {"scale", "scale offset, %"},   {"time_offset", "time offset, ms"}};
  const std::string tmp_png = png_path + ".tmp.png";
  std::string script =
      "set terminal pngcairo size 1600,800 font ',10'\n"
      "set output '" +
      tmp_png +
      "'\n"
      "set datafile separator ','\n"
      "set key off\nset grid\nset ylabel 'cost'\nset format y '%.4g'\n"
      "set arrow from 0, graph 0 to 0, graph 1 nohead dashtype 2 lc rgb 'gray40'\n"
      "set multiplot layout 2,4 title '" +
      title + "'\n";
  for (const std::string& name : params) {
    script += "set xlabel '" + kLabels.at(name) + "'\n";
    script += "plot '" + csv_path + "' every ::1 using (strcol(1) eq '" + name +
              "' ? $3 : NaN):5 with linespoints pt 7 ps 0.5\n";
  }
  script += "unset multiplot\n";
  const std::string script_path = png_path + ".gp";
  write_text_file(script_path, script);
  const int rc = std::system(("gnuplot '" + script_path + "' 2> /dev/null").c_str());
  std::remove(script_path.c_str());
  if (rc != 0 || std::rename(tmp_png.c_str(), png_path.c_str()) != 0) {
    std::remove(tmp_png.c_str());
    throw Error(png_path + ": gnuplot failed to draw the sweep");
  }
}

}  // namespace rqecal::cli
