"""JAX simulation of the designed network (MATH.md sections 5 and 7)."""
