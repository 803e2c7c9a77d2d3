#pragma once
// The one error type of rqecal. Messages name the file, the line and the field when input is at
// fault, so the CLI can print them as they are.
#include <stdexcept>
#include <string>

namespace rqecal {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace rqecal
