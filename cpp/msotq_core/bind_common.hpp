// Helpers shared by the bind_*.cpp files: checked conversion of NumPy arrays.
#pragma once
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>

namespace msotq {
namespace py = pybind11;

using ArrayD = py::array_t<double, py::array::c_style | py::array::forcecast>;

// Throws ValueError unless `a` is an N x cols float64 array.
inline void require_cols(const ArrayD& a, py::ssize_t cols, const char* what) {
  if (a.ndim() != 2 || a.shape(1) != cols) {
    throw std::invalid_argument(std::string(what) + ": expected an N x " + std::to_string(cols) +
                                " array");
  }
}

inline ArrayD to_array(std::vector<double>&& v, py::ssize_t cols) {
  const py::ssize_t rows = static_cast<py::ssize_t>(v.size()) / cols;
  ArrayD out({rows, cols});
  std::copy(v.begin(), v.end(), out.mutable_data());
  return out;
}

}  // namespace msotq
