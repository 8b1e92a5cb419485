//! # cusp FMU export
//!
//! FMI 2.0 (Co-Simulation and Model Exchange) and FMI 3.0 Co-Simulation through the C ABI,
//! for lpn circulation models. No panic crosses the ABI.
