"""JAX simulation of the designed network (docs/math.md sections 5 and 7)."""
