// The private extension msotq._core. Each topic registers itself from its bind_*.cpp file.
#include <pybind11/pybind11.h>

namespace py = pybind11;

namespace msotq {
void register_voxel(py::module_& m);
void register_ikdtree(py::module_& m);
void register_lio(py::module_& m);
void register_de(py::module_& m);
void register_occupancy(py::module_& m);
void register_stereo_ba(py::module_& m);
void register_trot(py::module_& m);
void register_pinhole(py::module_& m);
}  // namespace msotq

PYBIND11_MODULE(_core, m) {
  m.doc() = "MSOT-Q C++ core (private; use the msotq façade modules)";
  m.attr("__core_version__") = "0.1.0";
  msotq::register_voxel(m);
  msotq::register_ikdtree(m);
  msotq::register_lio(m);
  msotq::register_de(m);
  msotq::register_occupancy(m);
  msotq::register_stereo_ba(m);
  msotq::register_trot(m);
  msotq::register_pinhole(m);
}
