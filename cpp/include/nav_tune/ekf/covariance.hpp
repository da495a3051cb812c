// Covariance primitives shared by the propagation (filter.hpp) and the fusion step
// (fusion.hpp): the Gram downdate P − W Wᵀ, combinations of P's columns, and the
// quaternion renormalisation with its covariance projection (the file comment of
// filter.hpp says why P is projected through J = blockdiag(I₆, (I − q̂q̂ᵀ)/|q|, I₇)).
//
// Each keeps an exactly symmetric P exactly symmetric: entry (r, c) and its twin (c, r)
// are computed from the same products in the same order, so no ½(P + Pᵀ) pass is needed.
// Fixed-size Eigen types and Eigen's packet primitives only: no allocation, no exceptions.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>

#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// P ← ½(P + Pᵀ) in place (for a P from outside; the filter keeps its own P symmetric).
inline void symmetrize(Covariance& p) {
  const Covariance t = p.transpose();
  p = 0.5 * (p + t);
}

/// P ← P − W Wᵀ on the whole matrix, column by column (contiguous packets of Eigen's
/// SIMD primitives: a plain loop was only partly vectorised, the compiler cannot rule out
/// that W aliases P). Entry (r, c) and its twin (c, r) are the same operations on the
/// same numbers, w_r0·w_c0 then w_rm·w_cm + acc for m = 1…K−1 with the packet
/// multiply-add, in the packet body as in the tail (products commute), so an exactly
/// symmetric P stays
/// exactly symmetric without a mirror pass (whose strided stores cost more than the
/// lower half's arithmetic).
template <int K>
inline void subtract_gram(Covariance& p, const Eigen::Matrix<double, kNumStates, K>& w) {
  namespace ei = Eigen::internal;
  using Packet = ei::packet_traits<double>::type;
  constexpr int kSize = ei::packet_traits<double>::size;
  const double* wd = w.data();
  for (int c = 0; c < kNumStates; ++c) {
    double wc[K];
    Packet wb[K];
    for (int m = 0; m < K; ++m) {
      wc[m] = w(c, m);
      wb[m] = ei::pset1<Packet>(wc[m]);
    }
    double* pc = p.data() + static_cast<std::ptrdiff_t>(c) * kNumStates;
    int r = 0;
    for (; r + kSize <= kNumStates; r += kSize) {
      Packet acc = ei::pmul(ei::ploadu<Packet>(wd + r), wb[0]);
      for (int m = 1; m < K; ++m) {
        acc = ei::pmadd(ei::ploadu<Packet>(wd + m * kNumStates + r), wb[m], acc);
      }
      ei::pstoreu(pc + r, ei::psub(ei::ploadu<Packet>(pc + r), acc));
    }
    for (; r < kNumStates; ++r) {
      // The packet operations on broadcasts, not Eigen's scalar pmadd: on some targets
      // (NEON) the packet multiply-add is fused and the scalar one is not, and row 16 of
      // column c must round exactly as row c of column 16 did in the packet loop.
      Packet acc = ei::pmul(ei::pset1<Packet>(wd[r]), wb[0]);
      for (int m = 1; m < K; ++m) {
        acc = ei::pmadd(ei::pset1<Packet>(wd[m * kNumStates + r]), wb[m], acc);
      }
      pc[r] = ei::pfirst(ei::psub(ei::pset1<Packet>(pc[r]), acc));
    }
  }
}

/// acc = Σ_t c[t] · P_{:,Cols_t} (+ P_{:,own} if Own): a combination of P's columns, the
/// building block of the covariance propagation. Written with Eigen's packet primitives:
/// the column offsets are compile-time constants and the T broadcast coefficients stay in
/// registers (Eigen's lazy products of these shapes, and plain loops, reload and
/// re-broadcast them for every packet). The scalar tail does the same operations in the
/// same order.
template <bool Own, int... Cols>
inline void combine_columns(const Covariance& p, const double* c, int own, double* acc) {
  namespace ei = Eigen::internal;
  using Packet = ei::packet_traits<double>::type;
  constexpr int kSize = ei::packet_traits<double>::size;
  constexpr int kT = sizeof...(Cols);
  constexpr std::array<int, kT> cols{Cols...};
  const double* src = p.data();
  const double* a0 = src + static_cast<std::ptrdiff_t>(own) * kNumStates;
  Packet cb[kT];
  for (int t = 0; t < kT; ++t) {
    cb[t] = ei::pset1<Packet>(c[t]);
  }
  int r = 0;
  for (; r + kSize <= kNumStates; r += kSize) {
    Packet v = ei::pmul(cb[0], ei::ploadu<Packet>(src + cols[0] * kNumStates + r));
    for (int t = 1; t < kT; ++t) {
      v = ei::pmadd(cb[t], ei::ploadu<Packet>(src + cols[t] * kNumStates + r), v);
    }
    if constexpr (Own) {
      v = ei::padd(v, ei::ploadu<Packet>(a0 + r));
    }
    ei::pstoreu(acc + r, v);
  }
  for (; r < kNumStates; ++r) {
    double v = c[0] * src[cols[0] * kNumStates + r];
    for (int t = 1; t < kT; ++t) {
      v = ei::pmadd(c[t], src[cols[t] * kNumStates + r], v);
    }
    if constexpr (Own) {
      v += a0[r];
    }
    acc[r] = v;
  }
}

/// Renormalise q and project P through the renormalisation Jacobian (filter.hpp),
/// for an exactly symmetric P; P stays exactly symmetric. `x`'s quaternion must be
/// non-zero.
///
/// J = (I − q̂q̂ᵀ)/|q| is a rank-one correction of the identity on the quaternion, so
/// J P Jᵀ changes only the four quaternion rows and columns, and is formed from
/// u = P_{:,q} q̂ in O(17·4) instead of two 4×17 products:
///   outside the q block:  P_{c,q_k} = P_{q_k,c} ← (P_{q_k,c} − q̂_k u_c)/|q|,
///   the q block:  P_qq ← (P_qq − q̂u_qᵀ − u_q q̂ᵀ + (q̂ᵀu_q) q̂q̂ᵀ)/|q|²  (upper, mirrored).
/// Everything goes by columns: u_c from column c's own four q rows (P is symmetric), the
/// q rows of every other column as one 4-vector, the q columns as whole segments. Each
/// entry outside the q block and its twin are the same operation on the same numbers,
/// so no mirror pass (whose strided scalar stores are slow, and stall the packet loads
/// of the next operation that reads those columns) is needed.
inline void project_attitude(StateVector& x, Covariance& p) {
  const Quat q = attitude(x);
  const double inv_n = 1.0 / q.norm();
  const Quat qh = q * inv_n;
  // u_c = P_{q,c} · q̂ = (P_{:,q} q̂)_c (P symmetric): a combination of the four q columns,
  // summed in a fixed order, in the packets the columns were written in (no stall).
  StateVector u;
  combine_columns<false, kQuat, kQuat + 1, kQuat + 2, kQuat + 3>(p, qh.data(), 0, u.data());
  const Quat uq(u[kQuat], u[kQuat + 1], u[kQuat + 2], u[kQuat + 3]);
  const double c = qh.dot(uq);
  const Eigen::Matrix4d pqq = p.block<4, 4>(kQuat, kQuat);
  for (int col = 0; col < kNumStates; ++col) {
    if (col < kQuat || col >= kQuat + 4) {
      p.block<4, 1>(kQuat, col) = (p.block<4, 1>(kQuat, col) - qh * u[col]) * inv_n;
    }
  }
  for (int k = 0; k < 4; ++k) {
    auto column = p.col(kQuat + k);
    column.head<kQuat>() = (column.head<kQuat>() - qh[k] * u.head<kQuat>()) * inv_n;
    column.tail<kNumStates - kQuat - 4>() =
        (column.tail<kNumStates - kQuat - 4>() - qh[k] * u.tail<kNumStates - kQuat - 4>()) * inv_n;
  }
  // The q block by whole columns (4-vectors: two packets each), then its upper triangle
  // mirrored, so the block is exactly symmetric whatever the column arithmetic rounds.
  const double inv_n2 = inv_n * inv_n;
  Eigen::Matrix4d nq;
  for (int j = 0; j < 4; ++j) {
    nq.col(j) = (pqq.col(j) - qh * uq[j] - uq * qh[j] + qh * (c * qh[j])) * inv_n2;
  }
  // Each column stored whole, its lower part taken from the upper triangle (the mirror),
  // so that a later 4-wide load of the column is forwarded from one store.
  auto& b = nq;
  p.block<4, 1>(kQuat, kQuat) = Quat(b(0, 0), b(0, 1), b(0, 2), b(0, 3));
  p.block<4, 1>(kQuat, kQuat + 1) = Quat(b(0, 1), b(1, 1), b(1, 2), b(1, 3));
  p.block<4, 1>(kQuat, kQuat + 2) = Quat(b(0, 2), b(1, 2), b(2, 2), b(2, 3));
  p.block<4, 1>(kQuat, kQuat + 3) = Quat(b(0, 3), b(1, 3), b(2, 3), b(3, 3));
  x.segment<4>(kQuat) = qh;
}

/// Project the quaternion block of P through the renormalisation Jacobian (see
/// filter.hpp), renormalise q; P is symmetrised first, so any P will do (the filter's
/// hot paths call project_attitude() directly on their exactly symmetric P).
inline void normalize_attitude(StateVector& x, Covariance& p) {
  symmetrize(p);
  project_attitude(x, p);
}

}  // namespace nav_tune::ekf
