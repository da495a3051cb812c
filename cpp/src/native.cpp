// nanobind bindings of nav_tune's C++ core: the one bindings file.
//
// Buffers come in as read-only byte views (bytes, bytearray, memoryview) and
// are scanned without copying, with the GIL released. Frame offsets go back
// as NumPy int64 arrays that own their storage.
//
// The EKF: its configuration structs field by field (names as config.hpp), a
// step-by-step filter for notebooks (Ekf), and the batch Replayer, which reads
// the caller's NumPy columns in place and runs with the GIL released.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <cstdint>
#include <cstring>
#include <optional>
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

/// A NumPy array of the given shape owning a moved column (no copy).
template <typename T>
nb::ndarray<nb::numpy, T> owned_array(ekf::Column<T>&& values,
                                      std::initializer_list<size_t> shape) {
  auto* owned = new ekf::Column<T>(std::move(values));
  nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<ekf::Column<T>*>(p); });
  return nb::ndarray<nb::numpy, T>(owned->data(), shape, owner);
}

nb::dict record_to_dict(const ekf::InnovationRecord& r) {
  nb::dict d;
  d["time"] = r.time;
  d["valid_time"] = r.valid_time;
  d["sensor"] = static_cast<int>(r.sensor);
  d["dim"] = r.dim;
  d["innovation"] = Eigen::VectorXd(r.innovation.head(r.dim));
  d["S"] = Eigen::MatrixXd(r.S.topLeftCorner(r.dim, r.dim));
  d["R"] = Eigen::MatrixXd(r.R.topLeftCorner(r.dim, r.dim));
  d["nis"] = r.nis;
  d["gate_ratio"] = r.gate_ratio;
  d["accepted"] = r.accepted;
  d["status"] = static_cast<int>(r.status);
  return d;
}

/// The step-by-step filter (notebooks, tests): one Python call per sample.
struct StepFilter {
  explicit StepFilter(const ekf::Config& c) : filter(std::make_unique<ekf::ReplayFilter>(c)) {}
  std::unique_ptr<ekf::ReplayFilter> filter;
};

/// The batch replayer and the arrays it reads (kept alive while it runs).
struct BatchReplayer {
  std::vector<nb::object> keep_alive;
  std::unique_ptr<ekf::Replayer> replayer;
};

const double* column(const nb::dict& cols, const char* key, size_t n, std::vector<nb::object>& keep,
                     bool optional = false) {
  if (!cols.contains(key)) {
    if (optional) {
      return nullptr;
    }
    throw nb::value_error((std::string("missing column ") + key).c_str());
  }
  nb::object obj = cols[key];
  auto arr = nb::cast<DoubleColumn>(obj);
  if (arr.shape(0) != n) {
    throw nb::value_error((std::string("column ") + key + " has the wrong length").c_str());
  }
  keep.push_back(obj);
  return arr.data();
}

size_t length_of(const nb::dict& cols, const std::string& prefix) {
  const std::string key = prefix + ".t";
  if (!cols.contains(key.c_str())) {
    return 0;
  }
  return nb::cast<DoubleColumn>(cols[key.c_str()]).shape(0);
}

/// '<name>.t', '<name>.v0'..'.v2' and optional '<name>.sigma0'..'.sigma2' into s.
void read_series(const nb::dict& cols, const std::string& name, std::vector<nb::object>& keep,
                 ekf::Vector3Series& s) {
  s.n = length_of(cols, name);
  if (s.n == 0) {
    return;
  }
  s.t = column(cols, (name + ".t").c_str(), s.n, keep);
  const char* axes[3] = {"0", "1", "2"};
  for (int i = 0; i < 3; ++i) {
    s.value[i] = column(cols, (name + ".v" + axes[i]).c_str(), s.n, keep);
    s.sigma[i] = column(cols, (name + ".sigma" + axes[i]).c_str(), s.n, keep, true);
  }
  if (s.sigma[0] == nullptr || s.sigma[1] == nullptr || s.sigma[2] == nullptr) {
    s.sigma = {nullptr, nullptr, nullptr};
  }
}

/// '<name>.t', '<name>.range' and bool '<name>.valid' into s.
void read_series(const nb::dict& cols, const std::string& name, std::vector<nb::object>& keep,
                 ekf::RangeSeries& s) {
  s.n = length_of(cols, name);
  if (s.n == 0) {
    return;
  }
  s.t = column(cols, (name + ".t").c_str(), s.n, keep);
  s.range = column(cols, (name + ".range").c_str(), s.n, keep);
  const std::string key = name + ".valid";
  nb::object obj = cols[key.c_str()];
  auto arr = nb::cast<BoolColumn>(obj);
  if (arr.shape(0) != s.n) {
    throw nb::value_error(("column " + key + " has the wrong length").c_str());
  }
  keep.push_back(obj);
  s.valid = arr.data();
}

/// '<name>.t' and '<name>.value' into s.
void read_series(const nb::dict& cols, const std::string& name, std::vector<nb::object>& keep,
                 ekf::ScalarSeries& s) {
  s.n = length_of(cols, name);
  if (s.n == 0) {
    return;
  }
  s.t = column(cols, (name + ".t").c_str(), s.n, keep);
  s.value = column(cols, (name + ".value").c_str(), s.n, keep);
}

/// The barometer's offset (aid/baro.hpp) as a dict: started, offset_m, offset_var_m2.
nb::dict baro_offset_to_dict(const ekf::Baro::AuxState& b) {
  nb::dict d;
  d["started"] = b.started;
  d["offset_m"] = b.offset_m;
  d["offset_var_m2"] = b.offset_var;
  return d;
}

ekf::ImuSeries imu_series(const nb::dict& cols, std::vector<nb::object>& keep) {
  ekf::ImuSeries s;
  s.n = length_of(cols, "imu");
  s.t = column(cols, "imu.t", s.n, keep);
  const char* a[3] = {"imu.ax", "imu.ay", "imu.az"};
  const char* g[3] = {"imu.gx", "imu.gy", "imu.gz"};
  for (int i = 0; i < 3; ++i) {
    s.accel[i] = column(cols, a[i], s.n, keep);
    s.gyro[i] = column(cols, g[i], s.n, keep);
  }
  return s;
}

nb::dict estimate_to_dict(ekf::EstimateRows&& rows) {
  const size_t n = rows.t.size();
  nb::dict d;
  d["t"] = owned_array(std::move(rows.t), {n});
  d["x"] = owned_array(std::move(rows.x), {n, static_cast<size_t>(ekf::kNumStates)});
  d["p_diag"] = owned_array(std::move(rows.p_diag), {n, static_cast<size_t>(ekf::kNumStates)});
  d["att_var"] = owned_array(std::move(rows.att_var), {n, size_t{3}});
  return d;
}

nb::dict records_to_dict(ekf::InnovationRows&& rows) {
  const size_t n = rows.t.size();
  const size_t dim = static_cast<size_t>(rows.dim);
  nb::dict d;
  d["dim"] = rows.dim;
  d["t"] = owned_array(std::move(rows.t), {n});
  d["valid_t"] = owned_array(std::move(rows.valid_t), {n});
  d["status"] = owned_array(std::move(rows.status), {n});
  d["nis"] = owned_array(std::move(rows.nis), {n});
  d["gate_ratio"] = owned_array(std::move(rows.gate_ratio), {n});
  d["innovation"] = owned_array(std::move(rows.innovation), {n, dim});
  d["s"] = owned_array(std::move(rows.s), {n, dim, dim});
  d["r"] = owned_array(std::move(rows.r), {n, dim, dim});
  return d;
}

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
      .def_rw("position_gate_chi2", &ekf::GpsConfig::position_gate_chi2)
      .def_rw("velocity_gate_chi2", &ekf::GpsConfig::velocity_gate_chi2);
  nb::class_<ekf::MagConfig>(m, "EkfMagConfig", "Magnetometer heading update (section 3.2.2).")
      .def(nb::init<>())
      .def_rw("enabled", &ekf::MagConfig::enabled)
      .def_rw("declination_rad", &ekf::MagConfig::declination_rad)
      .def_rw("rotation", &ekf::MagConfig::rotation)
      .def_rw("latency_s", &ekf::MagConfig::latency_s)
      .def_rw("heading_var_rad2", &ekf::MagConfig::heading_var_rad2)
      .def_rw("min_horizontal_fraction", &ekf::MagConfig::min_horizontal_fraction)
      .def_rw("gate_chi2", &ekf::MagConfig::gate_chi2);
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
            return record_to_dict(f.filter->update<ekf::GpsPosition>(t, {z, sigma}));
          },
          nb::arg("t"), nb::arg("position_ned"), nb::arg("sigma") = no_sigma)
      .def(
          "update_gps_velocity",
          [](StepFilter& f, double t, const Vec3& z, const Vec3& sigma) {
            return record_to_dict(f.filter->update<ekf::GpsVelocity>(t, {z, sigma}));
          },
          nb::arg("t"), nb::arg("velocity_ned"), nb::arg("sigma") = no_sigma)
      .def(
          "update_mag",
          [](StepFilter& f, double t, const Vec3& field) {
            return record_to_dict(f.filter->update<ekf::MagHeading>(t, {field}));
          },
          nb::arg("t"), nb::arg("field"))
      .def(
          "update_sonar",
          [](StepFilter& f, double t, double range, bool valid) {
            return record_to_dict(f.filter->update<ekf::Sonar>(t, {range, valid}));
          },
          nb::arg("t"), nb::arg("range_m"), nb::arg("valid") = true)
      .def(
          "update_radar",
          [](StepFilter& f, double t, double range, bool valid) {
            return record_to_dict(f.filter->update<ekf::Radar>(t, {range, valid}));
          },
          nb::arg("t"), nb::arg("range_m"), nb::arg("valid") = true)
      .def(
          "update_baro",
          [](StepFilter& f, double t, double pressure) {
            return record_to_dict(f.filter->update<ekf::Baro>(t, {pressure}));
          },
          nb::arg("t"), nb::arg("pressure_pa"))
      .def_prop_ro(
          "baro_offset",
          [](const StepFilter& f) { return baro_offset_to_dict(f.filter->aux_state<ekf::Baro>()); },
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
          [](BatchReplayer* self, const Config& config, const nb::dict& columns, bool static_mode,
             double static_duration_s, double init_t, const Vec17& init_x, const Mat17& init_p,
             double output_interval_s, bool validity_order) {
            new (self) BatchReplayer();
            ekf::ReplayInputs in;
            in.imu = imu_series(columns, self->keep_alive);
            ekf::AidSources::for_each([&](auto source) {
              using S = typename decltype(source)::type;
              read_series(columns, S::kName, self->keep_alive, in.series<S>());
            });
            ekf::InitSpec init;
            init.static_mode = static_mode;
            init.static_duration_s = static_duration_s;
            init.t = init_t;
            init.x = init_x;
            init.p = init_p;
            self->replayer = std::make_unique<ekf::Replayer>(
                config, in, init, output_interval_s,
                validity_order ? ekf::FusionOrder::kValidity : ekf::FusionOrder::kArrival);
          },
          nb::arg("config"), nb::arg("columns"), nb::arg("static_mode"),
          nb::arg("static_duration_s"), nb::arg("init_t"), nb::arg("init_x"), nb::arg("init_p"),
          nb::arg("output_interval_s"), nb::arg("validity_order") = false,
          "validity_order: fuse each measurement right after the state passes its validity "
          "time (offline; replay.hpp) instead of on arrival. columns: float64 C-contiguous 1-D "
          "arrays 'imu.t', 'imu.ax'..'imu.gz', "
          "'<gps_position|gps_velocity|mag>.t/.v0-.v2/.sigma0-.sigma2' (sigma optional), "
          "'<sonar|radar>.t/.range' and bool '.valid', 'baro.t/.value' (Pa); times in seconds.")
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
                     return baro_offset_to_dict(r.replayer->filter().aux_state<ekf::Baro>());
                   })
      .def_prop_ro("final_covariance",
                   [](const BatchReplayer& r) { return Mat17(r.replayer->filter().covariance()); })
      .def(
          "take_estimate",
          [](BatchReplayer& r) { return estimate_to_dict(std::move(r.replayer->estimate())); },
          "The estimate rows (moved out: call once, after run returned True).")
      .def(
          "take_records",
          [](BatchReplayer& r, int sensor) {
            if (sensor < 0 || sensor >= ekf::kNumSensors) {
              throw nb::index_error("sensor id out of range");
            }
            return records_to_dict(std::move(r.replayer->records(sensor)));
          },
          nb::arg("sensor"), "Innovation records of a sensor id (moved out: call once each).");
}
