// Output columns of the batch replay: fixed-capacity arrays appended to in place.
//
// Why not std::vector: a replay writes ~300 bytes of estimate per IMU sample (53 MB for a
// 30-minute flight at 100 Hz) and the time went to two places a vector cannot avoid:
// range insert of a run-time length (a libc memmove call per 17 doubles), and the kernel
// faulting in fresh 4 KiB pages one by one (one fault per 13 rows; on a VM that cost as
// much as the filter itself). A Column knows its capacity up front (the replay driver
// knows every count: at most one row per IMU sample, one record per measurement), so
// it never reallocates; appends of a compile-time length are inlined copies; and a
// large column asks the kernel for transparent huge pages (Linux madvise), one fault
// per 2 MiB. Capacity reserved but never written costs no memory when the block is
// fresh from the kernel (untouched pages are never backed).
//
// Allocation happens only in the constructor (the driver's, not the filter's, real-time
// contract); a Column is move-only and frees its memory in the destructor.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <type_traits>
#include <utility>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace nav_tune::ekf {

/// Raw storage of at least `bytes` (never a null pointer, contents undefined): malloc,
/// so that the memory of a finished replay is reused by the next (glibc keeps freed
/// blocks up to 32 MiB in its heap: no fault, no zeroing), with transparent huge pages
/// advised for the interior of a large block (fresh memory then faults in once per
/// 2 MiB instead of once per 4 KiB). Throws std::bad_alloc on failure.
class PageBuffer {
 public:
  PageBuffer() = default;
  explicit PageBuffer(std::size_t bytes) : data_(std::malloc(bytes > 0 ? bytes : 1)) {
    if (data_ == nullptr) {
      throw std::bad_alloc();
    }
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    constexpr std::size_t kHuge = std::size_t{2} << 20;
    if (bytes >= 2 * kHuge) {
      const std::size_t start = reinterpret_cast<std::size_t>(data_);
      const std::size_t first = (start + kHuge - 1) / kHuge * kHuge;
      const std::size_t last = (start + bytes) / kHuge * kHuge;
      // Advice only: when the kernel declines, nothing changes but the fault count.
      madvise(reinterpret_cast<void*>(first), last - first, MADV_HUGEPAGE);
    }
#endif
  }
  PageBuffer(PageBuffer&& o) noexcept : data_(std::exchange(o.data_, nullptr)) {}
  PageBuffer& operator=(PageBuffer&& o) noexcept {
    std::swap(data_, o.data_);
    return *this;
  }
  PageBuffer(const PageBuffer&) = delete;
  PageBuffer& operator=(const PageBuffer&) = delete;
  ~PageBuffer() { std::free(data_); }

  void* data() const { return data_; }

 private:
  void* data_ = nullptr;
};

/// A fixed-capacity array of trivially copyable T, appended to in place.
template <typename T>
class Column {
  static_assert(std::is_trivially_copyable_v<T>, "a Column holds plain numbers");

 public:
  Column() = default;
  explicit Column(std::size_t capacity) : buffer_(capacity * sizeof(T)), capacity_(capacity) {}
  Column(Column&& o) noexcept
      : buffer_(std::move(o.buffer_)),
        capacity_(std::exchange(o.capacity_, 0)),
        size_(std::exchange(o.size_, 0)) {}
  Column& operator=(Column&& o) noexcept {
    buffer_ = std::move(o.buffer_);
    capacity_ = std::exchange(o.capacity_, 0);
    size_ = std::exchange(o.size_, 0);
    return *this;
  }
  Column(const Column&) = delete;
  Column& operator=(const Column&) = delete;
  ~Column() = default;

  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  T* data() { return static_cast<T*>(buffer_.data()); }
  const T* data() const { return static_cast<const T*>(buffer_.data()); }
  const T& operator[](std::size_t i) const { return data()[i]; }

  /// Append one value. The caller guarantees the capacity (the driver sizes every
  /// column from its counts); beyond it the append is dropped rather than overrun.
  void push_back(T v) {
    if (size_ < capacity_) {
      T* out = data() + size_++;
      prefetch_ahead(out);
      *out = v;
    }
  }

  /// Room for K more values at the end (written by the caller), or nullptr when the
  /// capacity would be exceeded. K is a compile-time constant so copies into it inline.
  template <std::size_t K>
  T* extend() {
    if (size_ + K > capacity_) {
      return nullptr;
    }
    T* out = data() + size_;
    size_ += K;
    prefetch_ahead(out);
    return out;
  }

 private:
  /// Bytes ahead of an append to prefetch for writing: a few cache lines, so that the
  /// line is owned by the time the appends reach it (measured best at 256–512 B).
  static constexpr std::ptrdiff_t kPrefetchBytes = 512;

  /// Ask for the line kPrefetchBytes past `at` in the exclusive state. Appends run
  /// through memory that is not in any cache (53 MB of rows), and each line's
  /// read-for-ownership otherwise holds the stores behind it in the store buffer until
  /// it arrives: with the filter's own ~500 stores per IMU sample the buffer fills and
  /// the core stalls (a tenth of the replay). A prefetch past the end of the block is
  /// harmless (a hint, never a fault); the address is formed as an integer, since a
  /// pointer past the end of the block would be undefined behaviour.
  static void prefetch_ahead(const T* at) {
#if defined(__GNUC__) || defined(__clang__)
    const std::uintptr_t ahead = reinterpret_cast<std::uintptr_t>(at) + kPrefetchBytes;
    __builtin_prefetch(reinterpret_cast<const void*>(ahead), 1, 3);
#else
    static_cast<void>(at);
#endif
  }

  PageBuffer buffer_;
  std::size_t capacity_ = 0;
  std::size_t size_ = 0;
};

}  // namespace nav_tune::ekf
