//! Incompressible Navier–Stokes on the staggered grid (owned by the solver-core work).
