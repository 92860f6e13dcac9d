// ramgen/controller.hpp: a header-only C++17 face for the generated C99 RAM controllers.
//
//   ramgen::Controller<Traits>  owns one controller's state and work memory (allocated once,
//                               in create(); step() never allocates and never throws);
//   ramgen::Span<T>             a minimal view of contiguous doubles (C++17 has no std::span);
//   ramgen::Status              the generated status codes as an enum class;
//   ramgen::Result<T>           a value or a Status, exception-free (ok(), value(), error()).
//
// A controller is described by a traits struct, which RAMGEN_CONTROLLER_TRAITS writes for the
// prefix of a generated controller (ramgen/paper_arm.hpp, ramgen/panda.hpp do it for the
// shipped robots):
//
//   #include "ramgen/paper_arm.hpp"
//   auto made = ramgen::paper_arm::Controller::create_default();  // the scenario's gains and estimates
//   if (!made.ok()) return 1;
//   auto ctl = std::move(made).value();
//   auto tau = ctl.step(t, q, qd, x, xd, xd_dot, xd_ddot);        // Result<Span<const double>>
//   if (!tau.ok()) safe_stop(tau.error());
//
// Units and layouts are those of the generated header (SI units, matrices column-major).
#ifndef RAMGEN_CONTROLLER_HPP
#define RAMGEN_CONTROLLER_HPP

#include <array>
#include <cstddef>
#include <cstring>
#include <memory>
#include <new>
#include <optional>
#include <type_traits>
#include <utility>

namespace ramgen {

// A view of n contiguous T: from a pointer and a length, a C array, a std::array or any
// container with data() and size() (std::vector, Eigen vectors, ...).
template <class T>
class Span {
 public:
  constexpr Span() noexcept = default;
  constexpr Span(T* data, std::size_t size) noexcept : data_(data), size_(size) {}
  template <std::size_t N>
  constexpr Span(T (&a)[N]) noexcept : data_(a), size_(N) {}
  template <class C, class = std::enable_if_t<std::is_convertible_v<decltype(std::declval<C&>().data()), T*>>>
  constexpr Span(C& c) noexcept : data_(c.data()), size_(static_cast<std::size_t>(c.size())) {}
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T>>>
  constexpr Span(Span<U> s) noexcept : data_(s.data()), size_(s.size()) {}

  constexpr T* data() const noexcept { return data_; }
  constexpr std::size_t size() const noexcept { return size_; }
  constexpr bool empty() const noexcept { return size_ == 0; }
  constexpr T& operator[](std::size_t i) const noexcept { return data_[i]; }
  constexpr T* begin() const noexcept { return data_; }
  constexpr T* end() const noexcept { return data_ + size_; }

 private:
  T* data_ = nullptr;
  std::size_t size_ = 0;
};

// The generated status codes (<P>_OK, <P>_ERR_...; RAMGEN_CONTROLLER_TRAITS checks that a
// controller's codes are these), and out_of_memory for create().
enum class Status : int {
  ok = 0,
  nonfinite_input = 1,   // NaN/Inf in the inputs or gains: state untouched, tau = 0
  nonfinite_result = 3,  // the law produced a NaN/Inf: state untouched, tau = 0
  argument = 4,          // a NULL pointer, a bad gain, or (here) a view of the wrong length
  out_of_memory = -1,    // create(): the state and work could not be allocated
};

inline const char* to_string(Status s) noexcept {
  switch (s) {
    case Status::ok: return "ok";
    case Status::nonfinite_input: return "nonfinite_input";
    case Status::nonfinite_result: return "nonfinite_result";
    case Status::argument: return "argument";
    case Status::out_of_memory: return "out_of_memory";
  }
  return "unknown";
}

// A T or the Status that prevented it.  value() requires ok() (like std::optional's *).
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) noexcept(std::is_nothrow_move_constructible_v<T>) : value_(std::move(value)) {}
  Result(Status error) noexcept : error_(error == Status::ok ? Status::argument : error) {}

  bool ok() const noexcept { return value_.has_value(); }
  explicit operator bool() const noexcept { return ok(); }
  Status error() const noexcept { return ok() ? Status::ok : error_; }
  T& value() & noexcept { return *value_; }
  const T& value() const& noexcept { return *value_; }
  T&& value() && noexcept { return std::move(*value_); }

 private:
  std::optional<T> value_;
  Status error_ = Status::ok;
};

namespace detail {
template <class Field>
constexpr std::size_t length = std::extent_v<Field>;

inline bool copy_in(double* to, std::size_t n, Span<const double> from) noexcept {
  if (from.size() != n) return false;
  std::memcpy(to, from.data(), n * sizeof(double));
  return true;
}
}  // namespace detail

// One generated controller, with its state, work, gains, inputs and outputs in one block
// allocated by create().  Move-only; two objects are two independent controllers.
template <class Traits>
class Controller {
 public:
  using State = typename Traits::state;
  using Gains = typename Traits::gains;
  using Inputs = typename Traits::inputs;
  using Outputs = typename Traits::outputs;
  using Work = typename Traits::work;
  static constexpr std::size_t joints = detail::length<decltype(Inputs::q)>;
  static constexpr std::size_t tasks = detail::length<decltype(Inputs::x)>;

  // The gains g and the initial estimates (lengths those of the state's fields; theta_dk0
  // empty: theta_dk(theta_d0, theta_k0)).
  static Result<Controller> create(const Gains& g, Span<const double> theta_d0, Span<const double> theta_k0,
                                   Span<const double> theta_dk0, Span<const double> D0, Span<const double> P_d0,
                                   Span<const double> P_k0) noexcept {
    using S = State;
    if (theta_d0.size() != detail::length<decltype(S::theta_d)> ||
        theta_k0.size() != detail::length<decltype(S::theta_k)> ||
        !(theta_dk0.empty() || theta_dk0.size() == detail::length<decltype(S::theta_dk)>) ||
        D0.size() != detail::length<decltype(S::D)> || P_d0.size() != detail::length<decltype(S::P_d)> ||
        P_k0.size() != detail::length<decltype(S::P_k)>)
      return Status::argument;
    std::unique_ptr<Memory> m(new (std::nothrow) Memory());
    if (!m) return Status::out_of_memory;
    m->gains = g;
    const int rc = Traits::init(&m->state, theta_d0.data(), theta_k0.data(),
                                theta_dk0.empty() ? nullptr : theta_dk0.data(), D0.data(), P_d0.data(), P_k0.data());
    if (rc != 0) return static_cast<Status>(rc);
    return Controller(std::move(m));
  }

  // The gains and initial estimates of the scenario the generated <robot>_gains.h was made from.
  static Result<Controller> create_default() noexcept {
    std::unique_ptr<Memory> m(new (std::nothrow) Memory());
    if (!m) return Status::out_of_memory;
    Traits::gains_default(&m->gains);
    const int rc = Traits::init_default(&m->state);
    if (rc != 0) return static_cast<Status>(rc);
    return Controller(std::move(m));
  }

  // One control period: the measurements (q, qd [joints], x [tasks]) and the desired tasks;
  // returns a view of the torque to hold for the period (valid until the next step).
  Result<Span<const double>> step(double t, Span<const double> q, Span<const double> qd, Span<const double> x,
                                  Span<const double> xd, Span<const double> xd_dot,
                                  Span<const double> xd_ddot) noexcept {
    Inputs& in = m_->inputs;
    in.t = t;
    if (!(detail::copy_in(in.q, joints, q) && detail::copy_in(in.qd, joints, qd) &&
          detail::copy_in(in.x, tasks, x) && detail::copy_in(in.xd, tasks, xd) &&
          detail::copy_in(in.xd_dot, tasks, xd_dot) && detail::copy_in(in.xd_ddot, tasks, xd_ddot)))
      return Status::argument;
    return step(in);
  }

  // The same on a filled inputs struct.
  Result<Span<const double>> step(const Inputs& in) noexcept {
    const int rc = Traits::step(&m_->state, &m_->gains, &in, &m_->outputs, &m_->work);
    if (rc != 0) return static_cast<Status>(rc);
    return tau();
  }

  Span<const double> tau() const noexcept { return Span<const double>(m_->outputs.tau); }
  const Outputs& outputs() const noexcept { return m_->outputs; }  // diagnostics of the last step
  const State& state() const noexcept { return m_->state; }
  const Gains& gains() const noexcept { return m_->gains; }
  void set_gains(const Gains& g) noexcept { m_->gains = g; }

 private:
  struct Memory {
    State state;
    Work work;
    Gains gains;
    Inputs inputs;
    Outputs outputs;
  };
  explicit Controller(std::unique_ptr<Memory> m) noexcept : m_(std::move(m)) {}
  std::unique_ptr<Memory> m_;
};

}  // namespace ramgen

// The traits struct NAME of the generated controller with prefix P (functions P_init, P_step,
// types P_state, ...; P_gains_default and P_init_default from the robot's <robot>_gains.h,
// which must be included first) and upper-case prefix PU (PU_OK, PU_WORK_SIZE, ...).
#define RAMGEN_CONTROLLER_TRAITS(NAME, P, PU)                                                              \
  struct NAME {                                                                                            \
    using state = P##_state;                                                                               \
    using gains = P##_gains;                                                                               \
    using inputs = P##_inputs;                                                                             \
    using outputs = P##_outputs;                                                                           \
    using work = P##_work;                                                                                 \
    static_assert(PU##_OK == 0 && PU##_ERR_NONFINITE_INPUT == 1 && PU##_ERR_NONFINITE_RESULT == 3 &&       \
                      PU##_ERR_ARGUMENT == 4,                                                              \
                  "the status codes of " #P " are not those of ramgen::Status");                          \
    static_assert(sizeof(work) == PU##_WORK_SIZE * sizeof(double), #P "_work is not " #PU "_WORK_SIZE doubles"); \
    static int init(state* s, const double* theta_d0, const double* theta_k0, const double* theta_dk0,     \
                    const double* D0, const double* P_d0, const double* P_k0) noexcept {                   \
      return P##_init(s, theta_d0, theta_k0, theta_dk0, D0, P_d0, P_k0);                                   \
    }                                                                                                      \
    static int step(state* s, const gains* g, const inputs* in, outputs* out, work* w) noexcept {          \
      return P##_step(s, g, in, out, w);                                                                   \
    }                                                                                                      \
    static void gains_default(gains* g) noexcept { P##_gains_default(g); }                                 \
    static int init_default(state* s) noexcept { return P##_init_default(s); }                             \
  }

// ramgen::ROBOT::Traits and ramgen::ROBOT::Controller for the generated controller P / PU.
#define RAMGEN_ROBOT(ROBOT, P, PU)             \
  namespace ramgen {                           \
  namespace ROBOT {                            \
  RAMGEN_CONTROLLER_TRAITS(Traits, P, PU);     \
  using Controller = ramgen::Controller<Traits>; \
  }                                            \
  }                                            \
  static_assert(true, "")

#endif  // RAMGEN_CONTROLLER_HPP
