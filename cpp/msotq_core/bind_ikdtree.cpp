#include <limits>

#include "bind_common.hpp"
#include "ikdtree.hpp"

namespace msotq {
namespace {

Point3 to_point3(const ArrayD& a, const char* what) {
  if (a.ndim() != 1 || a.shape(0) != 3) {
    throw std::invalid_argument(std::string(what) + ": expected a length-3 vector");
  }
  return {a.data()[0], a.data()[1], a.data()[2]};
}

}  // namespace

void register_ikdtree(py::module_& m) {
  py::class_<IkdTree>(m, "IkdTree", "Incremental k-d tree (ikd-Tree) over 3D points; see ikdtree.hpp.")
      .def(py::init<double, double, double>(), py::arg("resolution_m"), py::arg("alpha_bal") = 0.6,
           py::arg("alpha_del") = 0.5)
      .def(
          "add_points",
          [](IkdTree& t, const ArrayD& points, bool downsample) {
            require_cols(points, 3, "IkdTree.add_points points");
            py::gil_scoped_release release;
            return t.add_points(points.data(), points.shape(0), downsample);
          },
          py::arg("points"), py::arg("downsample") = true)
      .def(
          "delete_box",
          [](IkdTree& t, const ArrayD& lo, const ArrayD& hi) {
            const Point3 a = to_point3(lo, "IkdTree.delete_box min_xyz");
            const Point3 b = to_point3(hi, "IkdTree.delete_box max_xyz");
            py::gil_scoped_release release;
            return t.delete_box(a, b);
          },
          py::arg("min_xyz"), py::arg("max_xyz"))
      .def(
          "delete_outside_box",
          [](IkdTree& t, const ArrayD& lo, const ArrayD& hi) {
            const Point3 a = to_point3(lo, "IkdTree.delete_outside_box min_xyz");
            const Point3 b = to_point3(hi, "IkdTree.delete_outside_box max_xyz");
            py::gil_scoped_release release;
            return t.delete_outside_box(a, b);
          },
          py::arg("min_xyz"), py::arg("max_xyz"))
      .def(
          "knn",
          [](const IkdTree& t, const ArrayD& queries, int k, double max_dist_sq) {
            require_cols(queries, 3, "IkdTree.knn queries");
            if (k < 1) throw std::invalid_argument("IkdTree.knn: k must be >= 1");
            const py::ssize_t m = queries.shape(0);
            ArrayD dist({m, static_cast<py::ssize_t>(k)});
            ArrayD pts({m, static_cast<py::ssize_t>(k), static_cast<py::ssize_t>(3)});
            double* d = dist.mutable_data();
            double* p = pts.mutable_data();
            {
              py::gil_scoped_release release;
              t.knn_batch(queries.data(), m, k, d, p, max_dist_sq);
            }
            return py::make_tuple(dist, pts);
          },
          py::arg("queries"), py::arg("k") = 5,
          py::arg("max_dist_sq") = std::numeric_limits<double>::infinity())
      .def(
          "add_points_to_empty_voxels",
          [](IkdTree& t, const ArrayD& points) {
            require_cols(points, 3, "IkdTree.add_points_to_empty_voxels points");
            py::gil_scoped_release release;
            return t.add_points_to_empty_voxels(points.data(), points.shape(0));
          },
          py::arg("points"))
      .def(
          "radius_search",
          [](const IkdTree& t, const ArrayD& q, double radius_m) {
            const Point3 c = to_point3(q, "IkdTree.radius_search q");
            std::vector<double> d, p;
            {
              py::gil_scoped_release release;
              t.radius_search(c, radius_m, d, p);
            }
            return py::make_tuple(to_array(std::move(d), 1).attr("reshape")(-1),
                                  to_array(std::move(p), 3));
          },
          py::arg("q"), py::arg("radius_m"))
      .def(
          "box_search",
          [](const IkdTree& t, const ArrayD& lo, const ArrayD& hi) {
            const Point3 a = to_point3(lo, "IkdTree.box_search min_xyz");
            const Point3 b = to_point3(hi, "IkdTree.box_search max_xyz");
            std::vector<double> out;
            {
              py::gil_scoped_release release;
              out = t.box_search(a, b);
            }
            return to_array(std::move(out), 3);
          },
          py::arg("min_xyz"), py::arg("max_xyz"))
      .def("points",
           [](const IkdTree& t) {
             std::vector<double> out;
             {
               py::gil_scoped_release release;
               out = t.points();
             }
             return to_array(std::move(out), 3);
           })
      .def("size", &IkdTree::size)
      .def("valid_size", &IkdTree::valid_size)
      .def("depth", &IkdTree::depth)
      .def("rebuild_count", &IkdTree::rebuild_count)
      .def("rebuilt_points", &IkdTree::rebuilt_points)
      .def_property_readonly("resolution_m", &IkdTree::resolution_m)
      .def_property_readonly("alpha_bal", &IkdTree::alpha_bal)
      .def_property_readonly("alpha_del", &IkdTree::alpha_del);
}

}  // namespace msotq
