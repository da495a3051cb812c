// The fusion step every aid source's update shares (thesis §3.2, eq. 7–10): from an
// Observation (innovation y = z − h(X̂) at the validity time, the Prediction's H and
// columns, R, the gate) it gates by NIS, forms the gain, corrects the current state and
// downdates P; the aid-source headers under aid/ only form the Observation.
//
// Covariance forms: P⁺ is always the Joseph form (I − KH) P (I − KH)ᵀ + K R Kᵀ, valid
// for any gain; for the optimal gain it is evaluated as eq. 10 in Gram form, P − W Wᵀ
// (exactly symmetric, half of a Joseph evaluation), for the heading-restricted gain of
// §3.2.2 as P − W Wᵀ + D S Dᵀ (heading_only_gain()). G = P Hᵀ and S = H G + R come from
// H's non-zero entries only, looked up in Prediction::columns.
//
// Real-time contract: fixed-size Eigen types and std::array only — no heap allocation,
// no exceptions; deterministic.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <cstdint>

#include "nav_tune/ekf/covariance.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// Index of the lowest set bit of a non-zero mask.
inline int lowest_set_bit(std::uint32_t bits) {
#if defined(__GNUC__) || defined(__clang__)
  return __builtin_ctz(bits);
#else
  int i = 0;
  while ((bits & 1u) == 0u) {
    bits >>= 1;
    ++i;
  }
  return i;
#endif
}

/// Cholesky factor S = L Lᵀ of a small symmetric S (lower L); false when a pivot is not
/// positive (S not positive definite, or NaN).
template <int M>
inline bool small_cholesky(const Eigen::Matrix<double, M, M>& s, Eigen::Matrix<double, M, M>& l) {
  l.setZero();
  for (int j = 0; j < M; ++j) {
    double d = s(j, j);
    for (int k = 0; k < j; ++k) {
      d -= l(j, k) * l(j, k);
    }
    if (!(d > 0.0)) {
      return false;
    }
    l(j, j) = std::sqrt(d);
    const double inv = 1.0 / l(j, j);
    for (int i = j + 1; i < M; ++i) {
      double v = s(i, j);
      for (int k = 0; k < j; ++k) {
        v -= l(i, k) * l(j, k);
      }
      l(i, j) = v * inv;
    }
  }
  return true;
}

/// The heading-only gain (§3.2.2) at state x for G = P Hᵀ and S: K = G/S with the quaternion rows
/// projected on the rotation about Down. That gain is K* + D, K* = G/S the optimal gain
/// and D non-zero in the four quaternion rows only, and the Joseph form of any gain
/// K* + D is P − K* S K*ᵀ + D S Dᵀ (the cross terms cancel because K* S = G): the Gram
/// update every update makes plus a 4×4 term, both exactly symmetric by construction.
inline StateVector heading_only_gain(const StateVector& x, const StateVector& g, double s) {
  StateVector k = g * (1.0 / s);
  // Direction of a rotation about Down: d/dδ [(cos δ/2, 0, 0, sin δ/2) ⊗ q] at δ = 0.
  const Quat v = 0.5 * quat_multiply(Quat(0.0, 0.0, 0.0, 1.0), attitude(x));
  k.segment<4>(kQuat) = (v.dot(k.segment<4>(kQuat)) / v.squaredNorm()) * v;
  return k;
}

/// The update of every aid source: gate, then K = P Hᵀ S⁻¹ (eq. 7), X ← X + K y on the current
/// state (eq. 9), and P⁺ equal to the Joseph form (I − KH) P (I − KH)ᵀ + K R Kᵀ:
/// * optimal gain: the Joseph form equals eq. 10, P − K H P = P − G S⁻¹ Gᵀ with
///   G = P Hᵀ; with S = L Lᵀ and W = G L⁻ᵀ that is P − W Wᵀ (and K y = W L⁻¹ y, NIS =
///   |L⁻¹ y|²). O(17²·M), exactly symmetric.
/// * heading-restricted gain (not optimal): P − K Gᵀ − G Kᵀ + K S Kᵀ, the Joseph form,
///   evaluated as P − W Wᵀ + D S Dᵀ (heading_only_gain()).
/// G and S are formed from H's non-zero entries only, found in the columns the
/// prediction names (Prediction::columns; for a finite P, skipping exact zeros changes
/// no sum; a non-finite entry of P that H does not read is not read).
/// A non-finite S (NaN from a diverged P in the entries H reads, or the yaw Jacobian at
/// pitch ±90°) or y, or an S that is not positive definite, is kDegenerate.
/// Fills rec's innovation, S, R, NIS, gate ratio and status; on acceptance (true) x and P
/// are updated, q renormalised and P projected, and dx is the state correction (the
/// caller moves its stored past states by it).
///
/// With Observation::split_vertical (M = 3) the horizontal rows 0–1 and the vertical row
/// 2 are gated apart, each on the NIS of its own block of S (the record's gate_ratio is
/// the larger of the two ratios; its NIS stays the whole innovation's). Both passing is
/// the ordinary update above; one passing fuses only its rows (the other rows of H, y
/// and R zeroed, R's diagonal 1 there: their columns of G and W are then exactly zero,
/// so the update is the reduced one), with status kRejectedVertical or
/// kRejectedHorizontal and `accepted` false. `passed` gets bit 0 set when the whole
/// innovation (or its horizontal rows) passed its gate, bit 1 when the vertical row did.
template <int M>
inline bool fuse(const Prediction<M>& pr, const Observation<M>& obs, StateVector& x, Covariance& p,
                 InnovationRecord& rec, StateVector& dx, unsigned& passed) {
  using MatM = Eigen::Matrix<double, M, M>;
  using VecM = Eigen::Matrix<double, M, 1>;
  using Gain = Eigen::Matrix<double, kNumStates, M>;
  const Eigen::Matrix<double, M, kNumStates>& h = pr.H;
  const Eigen::Matrix<double, M, 1>& y = obs.y;
  const MatM& r = obs.r;
  // H's non-zero entries (row i, column j), column-major, from the columns the
  // prediction names: scanning all 17·M entries, twice, cost more than the products.
  std::array<int, M * kNumStates> nz_row, nz_col;
  int nnz = 0;
  for (std::uint32_t bits = pr.columns & kAllStateColumns; bits != 0; bits &= bits - 1) {
    const int j = lowest_set_bit(bits);
    for (int i = 0; i < M; ++i) {
      if (h(i, j) != 0.0) {
        nz_row[nnz] = i;
        nz_col[nnz] = j;
        ++nnz;
      }
    }
  }
  Gain g = Gain::Zero();  // G = P Hᵀ = (H P)ᵀ, P symmetric
  for (int n = 0; n < nnz; ++n) {
    g.col(nz_row[n]) += h(nz_row[n], nz_col[n]) * p.col(nz_col[n]);
  }
  MatM s = r;  // S = H G + R, from H's non-zero entries (as G)
  for (int n = 0; n < nnz; ++n) {
    s.row(nz_row[n]) += h(nz_row[n], nz_col[n]) * g.row(nz_col[n]);
  }
  s = (0.5 * (s + s.transpose())).eval();  // exactly symmetric, as it is recorded
  rec.innovation.template head<M>() = y;
  rec.S.template topLeftCorner<M, M>() = s;
  rec.R.template topLeftCorner<M, M>() = r;
  MatM l;
  if (!s.allFinite() || !y.allFinite() || !small_cholesky<M>(s, l)) {
    rec.nis = NAN;
    rec.gate_ratio = NAN;
    rec.status = UpdateStatus::kDegenerate;
    return false;
  }
  VecM z = y;  // z = L⁻¹ y (forward substitution)
  for (int i = 0; i < M; ++i) {
    for (int k = 0; k < i; ++k) {
      z[i] -= l(i, k) * z[k];
    }
    z[i] /= l(i, i);
  }
  rec.nis = z.squaredNorm();
  passed = 0;
  if constexpr (M == 3) {
    if (obs.split_vertical) {
      // The horizontal 2×2 block's NIS in closed form (positive definite: S is), the
      // vertical row's y²/S₂₂.
      const double det = s(0, 0) * s(1, 1) - s(0, 1) * s(0, 1);
      const double nis_h =
          (s(1, 1) * y[0] * y[0] - 2.0 * s(0, 1) * y[0] * y[1] + s(0, 0) * y[1] * y[1]) / det;
      const double ratio_h = nis_h / obs.gate_chi2;
      const double ratio_v = y[2] * y[2] / s(2, 2) / obs.vertical_gate_chi2;
      rec.gate_ratio = ratio_h > ratio_v ? ratio_h : ratio_v;
      passed = (ratio_h <= 1.0 ? 1u : 0u) | (ratio_v <= 1.0 ? 2u : 0u);
      if (passed == 0 || (passed != 3 && !obs.partial_fusion)) {
        rec.status = UpdateStatus::kRejectedGate;
        passed = 0;  // nothing fused: neither group's clock restarts
        return false;
      }
      if (passed != 3) {  // fuse the passing rows alone (doc comment)
        Prediction<3> pr_part = pr;
        Observation<3> obs_part;
        obs_part.y = y;
        obs_part.r = r;
        obs_part.gate_chi2 = INFINITY;
        for (int i = 0; i < 3; ++i) {
          if ((i < 2 ? passed & 1u : passed & 2u) == 0) {
            pr_part.H.row(i).setZero();
            obs_part.y[i] = 0.0;
            obs_part.r.row(i).setZero();
            obs_part.r.col(i).setZero();
            obs_part.r(i, i) = 1.0;
          }
        }
        InnovationRecord part = rec;
        unsigned part_passed = 0;
        if (!fuse<3>(pr_part, obs_part, x, p, part, dx, part_passed)) {
          rec.status = part.status;
          passed = 0;
          return false;
        }
        rec.accepted = false;
        rec.status =
            passed == 1u ? UpdateStatus::kRejectedVertical : UpdateStatus::kRejectedHorizontal;
        return true;
      }
    }
  }
  if (passed == 0) {
    rec.gate_ratio = rec.nis / obs.gate_chi2;
    if (!(rec.gate_ratio <= 1.0)) {
      rec.status = UpdateStatus::kRejectedGate;
      return false;
    }
    passed = obs.split_vertical ? 3u : 1u;
  }
  Gain w = g;  // W = G L⁻ᵀ, column by column
  for (int j = 0; j < M; ++j) {
    for (int k = 0; k < j; ++k) {
      w.col(j) -= l(j, k) * w.col(k);
    }
    w.col(j) *= 1.0 / l(j, j);
  }
  const bool heading = M == 1 && obs.heading_only;  // heading-only updates are 1-D
  Quat d = Quat::Zero();  // heading only: D, the gain's change in the quaternion rows
  if (heading) {
    const StateVector k = heading_only_gain(x, g.col(0), s(0, 0));
    d = k.template segment<4>(kQuat) - g.template block<4, 1>(kQuat, 0) * (1.0 / s(0, 0));
    dx = k * y[0];
  } else {
    dx = w.lazyProduct(z);  // the optimal gain's K y = W L⁻¹ y
  }
  x += dx;
  subtract_gram<M>(p, w);
  if (heading) {                   // Joseph form of K* + D: P − W Wᵀ + S D Dᵀ (heading_only_gain())
    for (int j = 0; j < 4; ++j) {  // by columns, so the projection's loads of them forward
      p.template block<4, 1>(kQuat, kQuat + j) += (d * d[j]) * s(0, 0);
    }
  }
  project_attitude(x, p);
  rec.accepted = true;
  rec.status = UpdateStatus::kAccepted;
  return true;
}

/// fuse() without the gate groups' outcome.
template <int M>
inline bool fuse(const Prediction<M>& pr, const Observation<M>& obs, StateVector& x, Covariance& p,
                 InnovationRecord& rec, StateVector& dx) {
  unsigned passed = 0;
  return fuse<M>(pr, obs, x, p, rec, dx, passed);
}

}  // namespace nav_tune::ekf
