// What the two shared libraries of jaxsync's compiled CPU kernel (jaxsync/sim/kernel/)
// share: the shape of a buffer and the sizes of a call. The model's library
// (rk4_kernel.cc, built per closed loop) runs the steps; the binding's library
// (rk4_binding.cc, built once per number of agent types and precision) is XLA's FFI
// handler, which fills the struct Args of the generated jaxsync_args.h from the call's
// buffers and calls the model's jaxsync_entry(Args*) named by the call's "model"
// attribute.

#pragma once

#include <cstdint>
#include <string_view>

// The shape of one FFI buffer (the first four dimensions) and its element count.
struct Dims {
  int64_t d[4] = {0, 0, 0, 0};
  int64_t rank = 0, count = 0;
};

// The sizes of one call, read from the arguments' shapes (entry): samples S, agents N
// (all types, padded), ring-buffer slots L, edges E per graph, outputs nout, whether y is
// recorded, agents per type.
template <int NTYPES>
struct Sizes {
  int64_t S = 0, N = 0, L = 0, E = 0, nout = 0, SW = 0;   // SW: ring columns per slot
  bool record_y = false;
  int64_t slots[NTYPES] = {};
};
