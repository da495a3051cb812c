// The registry of aid sources: the one list from which the sensor ids, their count, the
// record dimensions and the replay's inputs and dispatch are derived.
//
// An aid source is a struct in its own header under aid/ (PX4 EKF2's one file per aid
// source), with only static members:
//   kName          its name: the Python sensor name (the binding's messages use it);
//   kDim           the measurement dimension M (1..3);
//   SourceConfig   its configuration struct (a member of Config), and
//                  config(const Config&) that picks it;
//   Measurement    one measurement (units in the header), and Series, the replay's
//                  columns of them (series.hpp), with at(series, j);
//   latency_s(c)   arrival − validity time of its measurements, s;
//   predict(c, past)  h(X) and H = ∂h/∂X at the past state, with Prediction::columns
//                  naming the states H may touch (tests/cpp/test_ekf.cpp checks H against
//                  finite differences and the columns for every registered source);
//   observe(c, past, z, pr, obs, why)  forms the Prediction and Observation the
//                  shared fusion step (fusion.hpp) applies, or says why the
//                  measurement is not used;
//   align(alignment, c, z)  what the measurement adds to a static alignment (§3.2.4).
// A source that keeps a state of its own outside the filter's 17 (the barometer's
// offset) declares it as AuxState; its observe() then takes that state and the filter's
// covariance as last arguments and after_fusion(c, record, aux) runs after the shared
// fusion step. The
// filter keeps one AuxState per such source and resets it when it (re)starts.
// Nothing there allocates or throws: Filter::update<Source>() runs it in real time.
//
// Adding an aid source: its header under aid/, its include, enumerator and list entry
// here (the same position in both), and its SourceConfig member in Config (config.hpp).
#pragma once

#include <array>
#include <cstdint>
#include <tuple>
#include <type_traits>

#include "nav_tune/ekf/aid/baro.hpp"
#include "nav_tune/ekf/aid/gps_position.hpp"
#include "nav_tune/ekf/aid/gps_velocity.hpp"
#include "nav_tune/ekf/aid/mag_heading.hpp"
#include "nav_tune/ekf/aid/range.hpp"
#include "nav_tune/ekf/innovation.hpp"

namespace nav_tune::ekf {

/// Which aid source an innovation record belongs to: its position in AidSources.
enum class SensorId : std::uint8_t {
  kGpsPosition = 0,
  kGpsVelocity = 1,
  kMagHeading = 2,
  kSonar = 3,
  kRadar = 4,
  kBaro = 5,
};

/// A type standing for aid source S (what for_each() and visit() hand their function).
template <class S>
struct SourceTag {
  using type = S;
};

/// The state an aid source keeps outside the filter's (NoAuxState: none).
struct NoAuxState {};
template <class S, class = void>
struct AuxStateOf {
  using type = NoAuxState;
};
template <class S>
struct AuxStateOf<S, std::void_t<typename S::AuxState>> {
  using type = typename S::AuxState;
};
/// Whether aid source S keeps an AuxState.
template <class S>
inline constexpr bool has_aux_state = !std::is_same_v<typename AuxStateOf<S>::type, NoAuxState>;

/// A compile-time list of aid sources.
template <class... S>
struct SourceList {
  static constexpr int size = static_cast<int>(sizeof...(S));
  /// f(SourceTag<S>{}) for every source, in list order.
  template <class F>
  static void for_each(F&& f) {
    (f(SourceTag<S>{}), ...);
  }
  /// f(SourceTag<S>{}) for the source at index k (nothing when k is out of range).
  template <class F>
  static void visit(int k, F&& f) {
    int i = 0;
    static_cast<void>(((i++ == k ? (f(SourceTag<S>{}), true) : false) || ...));
  }
  /// The index of T in the list (a compile error if T is not in it).
  template <class T>
  static constexpr int index_of() {
    static_assert((std::is_same_v<T, S> || ...), "not a registered aid source");
    int i = 0;
    static_cast<void>(((std::is_same_v<T, S> ? true : (++i, false)) || ...));
    return i;
  }
  /// One AuxState per source (NoAuxState for those without), in list order.
  using AuxStates = std::tuple<typename AuxStateOf<S>::type...>;
  /// Each source's measurement dimension, in list order.
  static constexpr std::array<int, sizeof...(S)> dims{S::kDim...};
};

/// Every aid source the filter fuses, in SensorId order: the registration.
using AidSources = SourceList<GpsPosition, GpsVelocity, MagHeading, Sonar, Radar, Baro>;

inline constexpr int kNumSensors = AidSources::size;

/// The SensorId of aid source S.
template <class S>
inline constexpr SensorId sensor_id = static_cast<SensorId>(AidSources::index_of<S>());

}  // namespace nav_tune::ekf
