// nanobind bindings of nav_tune's C++ core: the one bindings file.
//
// Buffers come in as read-only byte views (bytes, bytearray, memoryview) and
// are scanned without copying, with the GIL released. Frame offsets go back
// as NumPy int64 arrays that own their storage.
//
// The EKF: its configuration structs field by field (names as config.hpp), a
// step-by-step filter for notebooks (Ekf), and the batch Replayer, which runs with the
// GIL released. Its inputs are typed series (ImuSeries and one Vector3Series,
// RangeSeries or ScalarSeries per aid source, in SensorId order: ReplayInputs) that hold
// the caller's NumPy columns and are read in place; its results are typed rows
// (EstimateRows, InnovationRows) whose columns are read-only NumPy views.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <array>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "nav_tune/ekf/config.hpp"
#include "nav_tune/ekf/filter.hpp"
#include "nav_tune/ekf/replay.hpp"
#include "nav_tune/framing.hpp"

namespace nb = nanobind;
using nav_tune::framing::MavlinkCrcTable;
using nav_tune::framing::ScanResult;

namespace {

using Int64Array = nb::ndarray<nb::numpy, int64_t, nb::shape<-1>>;

/// Moves a std::vector into a NumPy array without copying its elements.
Int64Array to_numpy(std::vector<int64_t>&& values) {
  auto* owned = new std::vector<int64_t>(std::move(values));
  nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<std::vector<int64_t>*>(p); });
  return Int64Array(owned->data(), {owned->size()}, owner);
}

/// A contiguous read-only view of a Python buffer object.
struct ByteView {
  const uint8_t* data;
  size_t size;
};

ByteView view_of(const nb::bytes& buffer) {
  return {reinterpret_cast<const uint8_t*>(buffer.c_str()), buffer.size()};
}

nb::tuple to_python(ScanResult&& result) {
  return nb::make_tuple(to_numpy(std::move(result.starts)), to_numpy(std::move(result.lengths)),
                        result.crc_errors, result.skipped, result.consumed, result.truncated);
}

template <typename Fn>
nb::tuple scan_released(const nb::bytes& buffer, Fn&& fn) {
  const ByteView view = view_of(buffer);
  ScanResult result;
  {
    nb::gil_scoped_release release;
    result = fn(view.data, view.size);
  }
  return to_python(std::move(result));
}

}  // namespace

static void bind_ekf(nb::module_& m);

/// True when this CPU (and OS) runs x86-64-v3 code: AVX, AVX2, FMA, BMI1/2, F16C, LZCNT,
/// MOVBE, with the AVX register state enabled. Compilers that cannot ask for the level
/// (GCC < 12, clang < 16) ask for AVX2, FMA, BMI1 and BMI2, which every CPU with those
/// has together with the rest of the level. False off x86-64.
static bool cpu_has_x86_64_v3() {
#if defined(__x86_64__) && ((defined(__clang__) && __clang_major__ >= 16) || \
                            (!defined(__clang__) && defined(__GNUC__) && __GNUC__ >= 12))
  __builtin_cpu_init();
  return __builtin_cpu_supports("x86-64-v3") != 0;
#elif defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
         __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2");
#else
  return false;
#endif
}

// The module's name: _native, or that of the x86-64-v3 build of the same source (see
// CMakeLists.txt).
#ifndef NAV_TUNE_MODULE
#define NAV_TUNE_MODULE _native
#endif

NB_MODULE(NAV_TUNE_MODULE, m) {
  m.doc() = "nav_tune C++ core: frame scanners and checksums, the EKF and its replay driver";

  m.def("cpu_has_x86_64_v3", &cpu_has_x86_64_v3,
        "True when this CPU runs x86-64-v3 code (AVX2, FMA, ...): the replay then loads the "
        "extension's x86-64-v3 build.");

  m.def(
      "novatel_crc32",
      [](const nb::bytes& data) {
        const ByteView v = view_of(data);
        return nav_tune::framing::novatel_crc32(v.data, v.size);
      },
      nb::arg("data"), "NovAtel OEM4+ CRC-32 of ``data``.");
  m.def(
      "x25_crc",
      [](const nb::bytes& data, uint16_t seed) {
        const ByteView v = view_of(data);
        return nav_tune::framing::x25_crc(v.data, v.size, seed);
      },
      nb::arg("data"), nb::arg("seed") = 0xFFFF, "MAVLink CRC-16/MCRF4XX of ``data``.");
  m.def(
      "crc24q",
      [](const nb::bytes& data) {
        const ByteView v = view_of(data);
        return nav_tune::framing::crc24q(v.data, v.size);
      },
      nb::arg("data"), "RTCM 3 CRC-24Q of ``data``.");

  const char* scan_doc =
      "Scan ``buffer`` for verified frames. Returns (starts, lengths, crc_errors, "
      "skipped_bytes, consumed, truncated); bytes from ``consumed`` on begin a frame "
      "still incomplete (none when ``final``).";
  m.def(
      "scan_novatel",
      [](const nb::bytes& buffer, bool final) {
        return scan_released(buffer, [final](const uint8_t* d, size_t n) {
          return nav_tune::framing::scan_novatel(d, n, final);
        });
      },
      nb::arg("buffer"), nb::arg("final") = false, scan_doc);
  m.def(
      "scan_novatel_oem3",
      [](const nb::bytes& buffer, bool final, size_t max_record) {
        return scan_released(buffer, [final, max_record](const uint8_t* d, size_t n) {
          return nav_tune::framing::scan_novatel_oem3(d, n, final, max_record);
        });
      },
      nb::arg("buffer"), nb::arg("final") = false, nb::arg("max_record") = 8192, scan_doc);

  nb::class_<MavlinkCrcTable>(m, "MavlinkCrcTable",
                              "CRC_EXTRA byte per message id of a MAVLink dialect.")
      .def(nb::init<>())
      .def("set", &MavlinkCrcTable::set, nb::arg("msgid"), nb::arg("crc_extra"))
      .def("__len__", &MavlinkCrcTable::size);
  m.def(
      "scan_mavlink",
      [](const nb::bytes& buffer, const MavlinkCrcTable& table, bool final) {
        return scan_released(buffer, [&table, final](const uint8_t* d, size_t n) {
          return nav_tune::framing::scan_mavlink(d, n, final, table);
        });
      },
      nb::arg("buffer"), nb::arg("table"), nb::arg("final") = false, scan_doc);

  bind_ekf(m);
}

// ---------------------------------------------------------------------------
// EKF
// ---------------------------------------------------------------------------

// Inside nav_tune (renamed in the x86-64-v3 build, see CMakeLists.txt): nanobind knows a
// bound class by its C++ type, so the two builds' wrapper types must be distinct types.
namespace nav_tune::python {
namespace {

namespace ekf = nav_tune::ekf;

using DoubleColumn = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using BoolColumn = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Columns3 = std::array<DoubleColumn, 3>;
template <typename T>
using NumpyView = nb::ndarray<nb::numpy, const T>;

/// A caller's column as a NumPy array again (the same memory, read-only).
template <typename T>
NumpyView<T> as_numpy(const nb::ndarray<const T, nb::ndim<1>, nb::c_contig, nb::device::cpu>& c) {
  return NumpyView<T>(c);
}

nb::tuple as_numpy(const Columns3& c) {
  return nb::make_tuple(as_numpy(c[0]), as_numpy(c[1]), as_numpy(c[2]));
}

/// A read-only NumPy view of a C++ column, of the given shape, that keeps `owner` (the
/// Python object holding the column) alive.
template <typename T, typename Owner>
NumpyView<T> view(const ekf::Column<T>& values, std::initializer_list<size_t> shape,
                  const Owner& owner) {
  return NumpyView<T>(values.data(), shape, nb::find(owner));
}

void check_length(const char* series, const char* column, size_t got, size_t n) {
  if (got != n) {
    throw nb::value_error((std::string(series) + ": " + column + " has " + std::to_string(got) +
                           " samples, t has " + std::to_string(n))
                              .c_str());
  }
}

void check_lengths(const char* series, const char* column, const Columns3& c, size_t n) {
  for (int i = 0; i < 3; ++i) {
    check_length(series, (std::string(column) + "[" + std::to_string(i) + "]").c_str(),
                 c[i].shape(0), n);
  }
}

std::array<const double*, 3> pointers(const Columns3& c) {
  return {c[0].data(), c[1].data(), c[2].data()};
}

/// The bound class of a series type of series.hpp or replay.hpp: the series (pointers into
/// the caller's arrays) and the arrays themselves, held while the series lives. The arrays
/// are read in place when they are float64 (bool for flags), 1-D and C-contiguous, else
/// converted once, here.
template <class Series>
struct Held;

template <>
struct Held<ekf::ImuSeries> {
  Held(DoubleColumn t_, Columns3 accel_, Columns3 gyro_)
      : t(std::move(t_)), accel(std::move(accel_)), gyro(std::move(gyro_)) {
    series.n = t.shape(0);
    check_lengths("ImuSeries", "accel", accel, series.n);
    check_lengths("ImuSeries", "gyro", gyro, series.n);
    series.t = t.data();
    series.accel = pointers(accel);
    series.gyro = pointers(gyro);
  }
  DoubleColumn t;
  Columns3 accel, gyro;
  ekf::ImuSeries series;
};

template <>
struct Held<ekf::Vector3Series> {
  Held(DoubleColumn t_, Columns3 value_, std::optional<Columns3> sigma_)
      : t(std::move(t_)), value(std::move(value_)), sigma(std::move(sigma_)) {
    series.n = t.shape(0);
    check_lengths("Vector3Series", "value", value, series.n);
    series.t = t.data();
    series.value = pointers(value);
    if (sigma.has_value()) {
      check_lengths("Vector3Series", "sigma", *sigma, series.n);
      series.sigma = pointers(*sigma);
    }
  }
  DoubleColumn t;
  Columns3 value;
  std::optional<Columns3> sigma;
  ekf::Vector3Series series;
};

template <>
struct Held<ekf::RangeSeries> {
  Held(DoubleColumn t_, DoubleColumn range_m_, BoolColumn valid_)
      : t(std::move(t_)), range_m(std::move(range_m_)), valid(std::move(valid_)) {
    series.n = t.shape(0);
    check_length("RangeSeries", "range_m", range_m.shape(0), series.n);
    check_length("RangeSeries", "valid", valid.shape(0), series.n);
    series.t = t.data();
    series.range = range_m.data();
    series.valid = valid.data();
  }
  DoubleColumn t, range_m;
  BoolColumn valid;
  ekf::RangeSeries series;
};

template <>
struct Held<ekf::ScalarSeries> {
  Held(DoubleColumn t_, DoubleColumn value_) : t(std::move(t_)), value(std::move(value_)) {
    series.n = t.shape(0);
    check_length("ScalarSeries", "value", value.shape(0), series.n);
    series.t = t.data();
    series.value = value.data();
  }
  DoubleColumn t, value;
  ekf::ScalarSeries series;
};

/// The Replayer's inputs: the IMU series and one series per aid source, by SensorId, each
/// of its source's Series type (the Python objects held: they hold the arrays).
struct HeldInputs {
  ekf::ReplayInputs in;
  nb::object imu;
  nb::list aid;
};

HeldInputs* make_inputs(HeldInputs* self, nb::handle imu, const nb::sequence& aid) {
  if (nb::len(aid) != static_cast<size_t>(ekf::kNumSensors)) {
    throw nb::value_error(("ReplayInputs: aid has " + std::to_string(nb::len(aid)) +
                           " series, expected one per aid source (" +
                           std::to_string(ekf::kNumSensors) + ")")
                              .c_str());
  }
  ekf::ReplayInputs in;
  in.imu = nb::cast<const Held<ekf::ImuSeries>&>(imu).series;
  nb::list held;
  ekf::AidSources::for_each([&](auto source) {
    using S = typename decltype(source)::type;
    using H = Held<typename S::Series>;
    constexpr int k = ekf::AidSources::index_of<S>();
    nb::object item = aid[k];
    if (!nb::isinstance<H>(item)) {
      throw nb::type_error(("ReplayInputs: aid[" + std::to_string(k) + "] (" + S::kName +
                            ") must be a " + nb::type_name(nb::type<H>()).c_str() + ", got " +
                            nb::inst_name(item).c_str())
                               .c_str());
    }
    in.series<S>() = nb::cast<const H&>(item).series;
    held.append(item);
  });
  return new (self) HeldInputs{in, nb::borrow(imu), held};
}

/// The step-by-step filter (notebooks, tests): one Python call per sample.
struct StepFilter {
  explicit StepFilter(const ekf::Config& c) : filter(std::make_unique<ekf::ReplayFilter>(c)) {}
  std::unique_ptr<ekf::ReplayFilter> filter;
};

/// The batch replayer and its inputs (held: the replayer reads their arrays while it runs).
struct BatchReplayer {
  nb::object inputs;
  std::unique_ptr<ekf::Replayer> replayer;
};

}  // namespace
}  // namespace nav_tune::python

static void bind_ekf(nb::module_& m) {
  using namespace nav_tune::python;  // NOLINT(google-build-using-namespace)
  using ekf::Config;
  nb::class_<ekf::ProcessNoise>(m, "EkfProcessNoise", "Continuous-time process noise (eq. 6).")
      .def(nb::init<>())
      .def_rw("accel_var_m2ps3", &ekf::ProcessNoise::accel_var_m2ps3)
      .def_rw("quat_var_ps", &ekf::ProcessNoise::quat_var_ps)
      .def_rw("accel_bias_var_m2ps5", &ekf::ProcessNoise::accel_bias_var_m2ps5)
      .def_rw("gyro_bias_var_rad2ps3", &ekf::ProcessNoise::gyro_bias_var_rad2ps3)
      .def_rw("terrain_var_m2ps", &ekf::ProcessNoise::terrain_var_m2ps)
      .def_rw("terrain_var_per_speed2_s", &ekf::ProcessNoise::terrain_var_per_speed2_s);
  nb::class_<ekf::GpsConfig>(m, "EkfGpsConfig", "GPS position and velocity updates (eq. 11-16).")
      .def(nb::init<>())
      .def_rw("enabled", &ekf::GpsConfig::enabled)
      .def_rw("antenna_position_m", &ekf::GpsConfig::antenna_position_m)
      .def_rw("position_latency_s", &ekf::GpsConfig::position_latency_s)
      .def_rw("velocity_latency_s", &ekf::GpsConfig::velocity_latency_s)
      .def_rw("position_var_m2", &ekf::GpsConfig::position_var_m2)
      .def_rw("velocity_var_m2ps2", &ekf::GpsConfig::velocity_var_m2ps2)
      .def_rw("use_receiver_sigma", &ekf::GpsConfig::use_receiver_sigma)
      .def_rw("receiver_sigma_scale", &ekf::GpsConfig::receiver_sigma_scale)
      .def_rw("lever_arm_jacobian", &ekf::GpsConfig::lever_arm_jacobian)
      .def_rw("lever_arm_gyro_var_rad2ps", &ekf::GpsConfig::lever_arm_gyro_var_rad2ps)
      .def_rw("horizontal_position_gate_chi2", &ekf::GpsConfig::horizontal_position_gate_chi2)
      .def_rw("vertical_position_gate_chi2", &ekf::GpsConfig::vertical_position_gate_chi2)
      .def_rw("partial_position_fusion", &ekf::GpsConfig::partial_position_fusion)
      .def_rw("velocity_gate_chi2", &ekf::GpsConfig::velocity_gate_chi2)
      .def_rw("reset_timeout_s", &ekf::GpsConfig::reset_timeout_s);
  nb::class_<ekf::MagConfig>(m, "EkfMagConfig", "Magnetometer heading update (section 3.2.2).")
      .def(nb::init<>())
      .def_rw("enabled", &ekf::MagConfig::enabled)
      .def_rw("declination_rad", &ekf::MagConfig::declination_rad)
      .def_rw("rotation", &ekf::MagConfig::rotation)
      .def_rw("latency_s", &ekf::MagConfig::latency_s)
      .def_rw("heading_var_rad2", &ekf::MagConfig::heading_var_rad2)
      .def_rw("min_horizontal_fraction", &ekf::MagConfig::min_horizontal_fraction)
      .def_rw("gate_chi2", &ekf::MagConfig::gate_chi2)
      .def_rw("heading_only", &ekf::MagConfig::heading_only);
  nb::class_<ekf::RangeConfig>(m, "EkfRangeConfig", "A range altimeter (eq. 19-21).")
      .def(nb::init<>())
      .def_rw("enabled", &ekf::RangeConfig::enabled)
      .def_rw("position_m", &ekf::RangeConfig::position_m)
      .def_rw("latency_s", &ekf::RangeConfig::latency_s)
      .def_rw("min_range_m", &ekf::RangeConfig::min_range_m)
      .def_rw("max_range_m", &ekf::RangeConfig::max_range_m)
      .def_rw("sigma0_m", &ekf::RangeConfig::sigma0_m)
      .def_rw("sigma_fraction", &ekf::RangeConfig::sigma_fraction)
      .def_rw("mount_jacobian", &ekf::RangeConfig::mount_jacobian)
      .def_rw("gate_chi2", &ekf::RangeConfig::gate_chi2);
  nb::class_<ekf::BaroConfig>(m, "EkfBaroConfig", "Barometric height update with its offset.")
      .def(nb::init<>())
      .def_rw("enabled", &ekf::BaroConfig::enabled)
      .def_rw("latency_s", &ekf::BaroConfig::latency_s)
      .def_rw("height_var_m2", &ekf::BaroConfig::height_var_m2)
      .def_rw("offset_state", &ekf::BaroConfig::offset_state)
      .def_rw("offset_drift_var_m2ps", &ekf::BaroConfig::offset_drift_var_m2ps)
      .def_rw("qnh_pa", &ekf::BaroConfig::qnh_pa)
      .def_rw("gate_chi2", &ekf::BaroConfig::gate_chi2);
  nb::class_<ekf::InitConfig>(m, "EkfInitConfig", "Initial 1-sigma after static alignment.")
      .def(nb::init<>())
      .def_rw("position_sigma_m", &ekf::InitConfig::position_sigma_m)
      .def_rw("velocity_sigma_mps", &ekf::InitConfig::velocity_sigma_mps)
      .def_rw("quat_sigma", &ekf::InitConfig::quat_sigma)
      .def_rw("accel_bias_sigma_mps2", &ekf::InitConfig::accel_bias_sigma_mps2)
      .def_rw("gyro_bias_sigma_radps", &ekf::InitConfig::gyro_bias_sigma_radps)
      .def_rw("terrain_sigma_m", &ekf::InitConfig::terrain_sigma_m);
  nb::class_<Config>(m, "EkfConfig", "The whole EKF configuration (SI; defaults: thesis Table 2).")
      .def(nb::init<>())
      .def_rw("gravity_mps2", &Config::gravity_mps2)
      .def_rw("imu_position_m", &Config::imu_position_m)
      .def_rw("covariance_interval_s", &Config::covariance_interval_s)
      .def_rw("max_imu_dt_s", &Config::max_imu_dt_s)
      .def_rw("imu_samples_instantaneous", &Config::imu_samples_instantaneous)
      .def_rw("rate_window_s", &Config::rate_window_s)
      .def_rw("process", &Config::process)
      .def_rw("gps", &Config::gps)
      .def_rw("mag", &Config::mag)
      .def_rw("sonar", &Config::sonar)
      .def_rw("radar", &Config::radar)
      .def_rw("baro", &Config::baro)
      .def_rw("init", &Config::init);

  using Vec3 = Eigen::Vector3d;
  using Vec17 = ekf::StateVector;
  using Mat17 = ekf::Covariance;
  const Vec3 no_sigma = Vec3::Constant(NAN);

  // The measurement columns (series.hpp, replay.hpp) the Replayer reads in place.
  using ImuHeld = Held<ekf::ImuSeries>;
  nb::class_<ImuHeld>(m, "ImuSeries",
                      "IMU samples: times (s), specific force (m/s^2) and rate (rad/s), body "
                      "FRD, as float64 columns (read in place).")
      .def(nb::init<DoubleColumn, Columns3, Columns3>(), nb::arg("t"), nb::arg("accel"),
           nb::arg("gyro"), "accel, gyro: three columns each (x, y, z), of t's length.")
      .def("__len__", [](const ImuHeld& s) { return s.series.n; })
      .def_prop_ro("t", [](const ImuHeld& s) { return as_numpy(s.t); })
      .def_prop_ro("accel", [](const ImuHeld& s) { return as_numpy(s.accel); })
      .def_prop_ro("gyro", [](const ImuHeld& s) { return as_numpy(s.gyro); });
  using Vector3Held = Held<ekf::Vector3Series>;
  nb::class_<Vector3Held>(m, "Vector3Series",
                          "A 3-vector measurement per arrival time (s) with an optional "
                          "reported 1-sigma per axis (NaN: none): GPS position NED m, GPS "
                          "velocity NED m/s, the magnetometer field in sensor axes, T.")
      .def(nb::init<DoubleColumn, Columns3, std::optional<Columns3>>(), nb::arg("t"),
           nb::arg("value"), nb::arg("sigma") = nb::none(),
           "value, sigma: three columns each, of t's length; sigma None: none reported.")
      .def("__len__", [](const Vector3Held& s) { return s.series.n; })
      .def_prop_ro("t", [](const Vector3Held& s) { return as_numpy(s.t); })
      .def_prop_ro("value", [](const Vector3Held& s) { return as_numpy(s.value); })
      .def_prop_ro("sigma", [](const Vector3Held& s) -> std::optional<nb::tuple> {
        if (!s.sigma.has_value()) {
          return std::nullopt;
        }
        return as_numpy(*s.sigma);
      });
  using RangeHeld = Held<ekf::RangeSeries>;
  nb::class_<RangeHeld>(m, "RangeSeries",
                        "Range altimeter readings: arrival time (s), range along the sensor "
                        "axis (m) and the valid-echo flag (bool).")
      .def(nb::init<DoubleColumn, DoubleColumn, BoolColumn>(), nb::arg("t"), nb::arg("range_m"),
           nb::arg("valid"))
      .def("__len__", [](const RangeHeld& s) { return s.series.n; })
      .def_prop_ro("t", [](const RangeHeld& s) { return as_numpy(s.t); })
      .def_prop_ro("range_m", [](const RangeHeld& s) { return as_numpy(s.range_m); })
      .def_prop_ro("valid", [](const RangeHeld& s) { return as_numpy(s.valid); });
  using ScalarHeld = Held<ekf::ScalarSeries>;
  nb::class_<ScalarHeld>(m, "ScalarSeries",
                         "One value per arrival time (s): the barometer's static pressure, Pa.")
      .def(nb::init<DoubleColumn, DoubleColumn>(), nb::arg("t"), nb::arg("value"))
      .def("__len__", [](const ScalarHeld& s) { return s.series.n; })
      .def_prop_ro("t", [](const ScalarHeld& s) { return as_numpy(s.t); })
      .def_prop_ro("value", [](const ScalarHeld& s) { return as_numpy(s.value); });
  nb::class_<HeldInputs>(m, "ReplayInputs",
                         "Every measurement a replay consumes: the IMU series and one series "
                         "per aid source, indexed by SensorId.")
      .def("__init__", &make_inputs, nb::arg("imu"), nb::arg("aid"),
           "aid[k]: the series of sensor id k, of that aid source's series type.")
      .def_prop_ro("imu", [](const HeldInputs& in) { return in.imu; })
      .def_prop_ro("aid", [](const HeldInputs& in) {
        return nb::steal<nb::tuple>(PySequence_Tuple(in.aid.ptr()));
      });

  // What the filter gives back.
  nb::class_<ekf::InnovationRecord>(m, "InnovationRecord",
                                    "One update, accepted or not (innovation.hpp).")
      .def_ro("time", &ekf::InnovationRecord::time)
      .def_ro("valid_time", &ekf::InnovationRecord::valid_time)
      .def_prop_ro("sensor",
                   [](const ekf::InnovationRecord& r) { return static_cast<int>(r.sensor); })
      .def_ro("dim", &ekf::InnovationRecord::dim)
      .def_prop_ro(
          "innovation",
          [](const ekf::InnovationRecord& r) { return Eigen::VectorXd(r.innovation.head(r.dim)); })
      .def_prop_ro("s",
                   [](const ekf::InnovationRecord& r) {
                     return Eigen::MatrixXd(r.S.topLeftCorner(r.dim, r.dim));
                   })
      .def_prop_ro("r",
                   [](const ekf::InnovationRecord& r) {
                     return Eigen::MatrixXd(r.R.topLeftCorner(r.dim, r.dim));
                   })
      .def_ro("nis", &ekf::InnovationRecord::nis)
      .def_ro("gate_ratio", &ekf::InnovationRecord::gate_ratio)
      .def_ro("accepted", &ekf::InnovationRecord::accepted)
      .def_prop_ro("status",
                   [](const ekf::InnovationRecord& r) { return static_cast<int>(r.status); });
  nb::class_<ekf::Baro::AuxState>(m, "BaroOffset",
                                  "The barometer's offset (aid/baro.hpp): pressure height - "
                                  "height above the origin, m, and its variance, m^2.")
      .def_ro("started", &ekf::Baro::AuxState::started)
      .def_ro("offset_m", &ekf::Baro::AuxState::offset_m)
      .def_ro("offset_var_m2", &ekf::Baro::AuxState::offset_var);
  nb::class_<ekf::EstimateRows>(m, "EstimateRows",
                                "The estimate rows of a replay (read-only views, row-major).")
      .def("__len__", [](const ekf::EstimateRows& e) { return e.t.size(); })
      .def_prop_ro(
          "t", [](const ekf::EstimateRows& e) { return view(e.t, {e.t.size()}, e); }, "s")
      .def_prop_ro(
          "x",
          [](const ekf::EstimateRows& e) {
            return view(e.x, {e.t.size(), static_cast<size_t>(ekf::kNumStates)}, e);
          },
          "n x 17 states")
      .def_prop_ro(
          "p_diag",
          [](const ekf::EstimateRows& e) {
            return view(e.p_diag, {e.t.size(), static_cast<size_t>(ekf::kNumStates)}, e);
          },
          "n x 17 covariance diagonal")
      .def_prop_ro(
          "att_var",
          [](const ekf::EstimateRows& e) { return view(e.att_var, {e.t.size(), size_t{3}}, e); },
          "n x 3 attitude error variance about N, E, D, rad^2");
  nb::class_<ekf::InnovationRows>(m, "InnovationRows",
                                  "The innovation records of one sensor (read-only views, "
                                  "row-major; innovation n x dim, s and r n x dim x dim).")
      .def("__len__", [](const ekf::InnovationRows& r) { return r.t.size(); })
      .def_ro("dim", &ekf::InnovationRows::dim)
      .def_prop_ro("t", [](const ekf::InnovationRows& r) { return view(r.t, {r.t.size()}, r); })
      .def_prop_ro("valid_t",
                   [](const ekf::InnovationRows& r) { return view(r.valid_t, {r.t.size()}, r); })
      .def_prop_ro("status",
                   [](const ekf::InnovationRows& r) { return view(r.status, {r.t.size()}, r); })
      .def_prop_ro("nis", [](const ekf::InnovationRows& r) { return view(r.nis, {r.t.size()}, r); })
      .def_prop_ro("gate_ratio",
                   [](const ekf::InnovationRows& r) { return view(r.gate_ratio, {r.t.size()}, r); })
      .def_prop_ro("innovation",
                   [](const ekf::InnovationRows& r) {
                     return view(r.innovation, {r.t.size(), static_cast<size_t>(r.dim)}, r);
                   })
      .def_prop_ro("s",
                   [](const ekf::InnovationRows& r) {
                     const auto d = static_cast<size_t>(r.dim);
                     return view(r.s, {r.t.size(), d, d}, r);
                   })
      .def_prop_ro("r", [](const ekf::InnovationRows& r) {
        const auto d = static_cast<size_t>(r.dim);
        return view(r.r, {r.t.size(), d, d}, r);
      });

  nb::class_<StepFilter>(m, "Ekf",
                         "The filter, one call per sample (for notebooks; replays use Replayer).")
      .def(nb::init<const Config&>(), nb::arg("config"))
      .def(
          "initialise",
          [](StepFilter& f, double t, const Vec17& x, const Mat17& p,
             const std::optional<Vec3>& accel, const std::optional<Vec3>& gyro) {
            if (accel.has_value() && gyro.has_value()) {
              f.filter->initialise(t, x, p, *accel, *gyro);
            } else {
              f.filter->initialise(t, x, p);
            }
          },
          nb::arg("t"), nb::arg("x"), nb::arg("p"), nb::arg("accel") = nb::none(),
          nb::arg("gyro") = nb::none(),
          "Start from state x (17) and P (17x17) at t; accel, gyro: the raw IMU sample at t "
          "(m/s^2, rad/s, body) the filter starts on (first history entry, first rate "
          "difference and trapezoid step), None: unknown.")
      .def(
          "propagate",
          [](StepFilter& f, double t, const Vec3& accel, const Vec3& gyro) {
            return static_cast<int>(f.filter->propagate(t, accel, gyro));
          },
          nb::arg("t"), nb::arg("accel"), nb::arg("gyro"),
          "IMU sample at t: 0 ok, 1 not initialised, 2 time not increasing, 3 gap.")
      .def(
          "update_gps_position",
          [](StepFilter& f, double t, const Vec3& z, const Vec3& sigma) {
            return f.filter->update<ekf::GpsPosition>(t, {z, sigma});
          },
          nb::arg("t"), nb::arg("position_ned"), nb::arg("sigma") = no_sigma)
      .def(
          "update_gps_velocity",
          [](StepFilter& f, double t, const Vec3& z, const Vec3& sigma) {
            return f.filter->update<ekf::GpsVelocity>(t, {z, sigma});
          },
          nb::arg("t"), nb::arg("velocity_ned"), nb::arg("sigma") = no_sigma)
      .def(
          "update_mag",
          [](StepFilter& f, double t, const Vec3& field) {
            return f.filter->update<ekf::MagHeading>(t, {field});
          },
          nb::arg("t"), nb::arg("field"))
      .def(
          "update_sonar",
          [](StepFilter& f, double t, double range, bool valid) {
            return f.filter->update<ekf::Sonar>(t, {range, valid});
          },
          nb::arg("t"), nb::arg("range_m"), nb::arg("valid") = true)
      .def(
          "update_radar",
          [](StepFilter& f, double t, double range, bool valid) {
            return f.filter->update<ekf::Radar>(t, {range, valid});
          },
          nb::arg("t"), nb::arg("range_m"), nb::arg("valid") = true)
      .def(
          "update_baro",
          [](StepFilter& f, double t, double pressure) {
            return f.filter->update<ekf::Baro>(t, {pressure});
          },
          nb::arg("t"), nb::arg("pressure_pa"))
      .def_prop_ro(
          "baro_offset",
          [](const StepFilter& f) { return ekf::Baro::AuxState(f.filter->aux_state<ekf::Baro>()); },
          "The barometer's offset: pressure height - height above the origin, m, and its "
          "variance.")
      .def_prop_ro("initialised", [](const StepFilter& f) { return f.filter->initialised(); })
      .def_prop_ro("time", [](const StepFilter& f) { return f.filter->time(); })
      .def_prop_ro("state", [](const StepFilter& f) { return Vec17(f.filter->state()); })
      .def_prop_ro("covariance", [](const StepFilter& f) { return Mat17(f.filter->covariance()); });

  nb::class_<BatchReplayer>(m, "Replayer",
                            "A whole log through the filter in C++ (columns read in place).")
      .def(
          "__init__",
          [](BatchReplayer* self, const Config& config, const HeldInputs& inputs, bool static_mode,
             double static_duration_s, double init_t, const Vec17& init_x, const Mat17& init_p,
             double output_interval_s, bool validity_order) {
            ekf::InitSpec init;
            init.static_mode = static_mode;
            init.static_duration_s = static_duration_s;
            init.t = init_t;
            init.x = init_x;
            init.p = init_p;
            new (self) BatchReplayer{
                nb::find(inputs),
                std::make_unique<ekf::Replayer>(
                    config, inputs.in, init, output_interval_s,
                    validity_order ? ekf::FusionOrder::kValidity : ekf::FusionOrder::kArrival)};
          },
          nb::arg("config"), nb::arg("inputs"), nb::arg("static_mode"),
          nb::arg("static_duration_s"), nb::arg("init_t"), nb::arg("init_x"), nb::arg("init_p"),
          nb::arg("output_interval_s"), nb::arg("validity_order") = false,
          "inputs: the IMU and aid series (held while the replayer lives); times in seconds. "
          "validity_order: fuse each measurement right after the state passes its validity "
          "time (offline; replay.hpp) instead of on arrival.")
      .def(
          "run",
          [](BatchReplayer& r, size_t max_imu_samples) {
            nb::gil_scoped_release release;
            return r.replayer->run(max_imu_samples);
          },
          nb::arg("max_imu_samples"),
          "Process up to max_imu_samples more IMU samples (GIL released); True when done.")
      .def_prop_ro("imu_consumed",
                   [](const BatchReplayer& r) { return r.replayer->imu_consumed(); })
      .def_prop_ro("imu_propagated",
                   [](const BatchReplayer& r) { return r.replayer->imu_propagated(); })
      .def_prop_ro("imu_skipped", [](const BatchReplayer& r) { return r.replayer->imu_skipped(); })
      .def_prop_ro("init_time", [](const BatchReplayer& r) { return r.replayer->init_time(); })
      .def_prop_ro("baro_offset",
                   [](const BatchReplayer& r) {
                     return ekf::Baro::AuxState(r.replayer->filter().aux_state<ekf::Baro>());
                   })
      .def_prop_ro("final_covariance",
                   [](const BatchReplayer& r) { return Mat17(r.replayer->filter().covariance()); })
      .def(
          "take_estimate",
          [](BatchReplayer& r) { return ekf::EstimateRows(std::move(r.replayer->estimate())); },
          "The estimate rows (moved out: call once, after run returned True).")
      .def(
          "take_records",
          [](BatchReplayer& r, int sensor) {
            if (sensor < 0 || sensor >= ekf::kNumSensors) {
              throw nb::index_error("sensor id out of range");
            }
            return ekf::InnovationRows(std::move(r.replayer->records(sensor)));
          },
          nb::arg("sensor"), "Innovation records of a sensor id (moved out: call once each).");
}
