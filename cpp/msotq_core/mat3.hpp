// Row-major 3x3 algebra and input checks shared by the LIO kernel and the window BA (no
// Eigen here: the matrices are tiny and fixed-size).
#pragma once

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace msotq {

inline void mat_mul3(const double* A, const double* B, double* C) {  // C = A B
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

inline void mat_t_mul3(const double* A, const double* B, double* C) {  // C = Aᵀ B
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) C[3 * i + j] = A[i] * B[j] + A[3 + i] * B[3 + j] + A[6 + i] * B[6 + j];
}

inline void mat_vec(const double* R, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = R[3 * i] * v[0] + R[3 * i + 1] * v[1] + R[3 * i + 2] * v[2];
}

inline void mat_t_vec(const double* R, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = R[i] * v[0] + R[3 + i] * v[1] + R[6 + i] * v[2];
}

inline void cross(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

inline void check_finite(const double* v, int n, const std::string& what) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) throw std::invalid_argument(what + " must be finite");
}

// Orthonormal to 1e-6 and det +1, else std::invalid_argument naming `what`.
inline void check_rotation(const double* R, const std::string& what) {
  check_finite(R, 9, what);
  double worst = 0.0;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const double dot = R[i] * R[j] + R[3 + i] * R[3 + j] + R[6 + i] * R[6 + j];
      worst = std::max(worst, std::fabs(dot - (i == j ? 1.0 : 0.0)));
    }
  double C[3];
  cross(R, R + 3, C);
  if (!(worst <= 1e-6) || C[0] * R[6] + C[1] * R[7] + C[2] * R[8] < 0.0)
    throw std::invalid_argument(what + " must be a rotation matrix (orthonormal, det +1)");
}

}  // namespace msotq
