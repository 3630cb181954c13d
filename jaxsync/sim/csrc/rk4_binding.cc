// The FFI binding of jaxsync's compiled CPU kernel (jaxsync/sim/kernel/): XLA's FFI
// handler that fills the struct Args of the call's buffers and attributes and runs the
// closed loop's kernel (rk4_kernel.cc, a library of its own) named by the attribute
// "model". It is built once per number of agent types and precision, for every closed
// loop: XLA's FFI templates are most of a build's time, the model's library needs none.
//
// kernel/ffi.py generates jaxsync_args.h (the number of agent types and the struct Args, from
// kernel.FFI_ARGS) and jaxsync_ffi.h (the handler's arguments, binding and symbol, from
// kernel.FFI_ARGS). The models are registered from Python (kernel.build) by
// jaxsync_register, with the address of their jaxsync_entry.

#include <cstring>
#include <mutex>
#include <string>
#include <string_view>
#include <unordered_map>

#include "xla/ffi/api/ffi.h"

#include "rk4_shared.h"
#include "jaxsync_args.h"

namespace ffi = xla::ffi;

template <typename B>
static Dims dims_of(const B& b) {
  Dims r;
  const auto s = b.dimensions();
  r.rank = (int64_t)s.size();
  for (int64_t k = 0; k < r.rank && k < 4; ++k) r.d[k] = s[k];
  r.count = (int64_t)b.element_count();
  return r;
}

// An input buffer: its data and shape.
template <typename P, typename B>
static void bind_in(const P*& data, Dims& d, const B& in) {
  data = in.typed_data();
  d = dims_of(in);
}

// An input that is also a result (input_output_aliases): work in the result's memory,
// the input copied there where XLA did not give both the same buffer.
template <typename P, typename B, typename R>
static void bind_inout(P*& data, Dims& d, const B& in, R& out) {
  data = out->typed_data();
  const P* i = in.typed_data();
  if (data != i) std::memcpy(data, i, sizeof(P) * in.element_count());
  d = dims_of(in);
}

// A result buffer: its data and shape.
template <typename P, typename R>
static void bind_out(P*& data, Dims& d, R& out) {
  data = out->typed_data();
  d = dims_of(*out);
}

// The registered models: cache key (the attribute "model") -> the model library's
// jaxsync_entry, which returns nullptr or the call's error.
using Entry = const char* (*)(void* args);

static std::mutex& table_lock() { static std::mutex m; return m; }
static std::unordered_map<std::string, Entry>& table() {
  static auto* t = new std::unordered_map<std::string, Entry>;
  return *t;
}

extern "C" void jaxsync_register(const char* model, void* entry) {
  std::lock_guard<std::mutex> g(table_lock());
  table()[model] = reinterpret_cast<Entry>(entry);
}

// Run the model's kernel on the bound arguments.
template <typename A>
static ffi::Error call(std::string_view model, A& a) {
  Entry f = nullptr;
  {
    std::lock_guard<std::mutex> g(table_lock());
    auto it = table().find(std::string(model));
    if (it != table().end()) f = it->second;
  }
  if (f == nullptr)
    return ffi::Error::InvalidArgument("jaxsync kernel: model " + std::string(model)
                                       + " is not registered in this process (kernel.build)");
  const char* err = f(&a);
  return err == nullptr ? ffi::Error::Success() : ffi::Error::InvalidArgument(err);
}

#include "jaxsync_ffi.h"
