//! Immersed-boundary coupling: kernels, interpolation, spreading, the IB time integrator.
