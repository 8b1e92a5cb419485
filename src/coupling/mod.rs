//! The 3D side's view of the circulation: one trait, several transports, the MCAP recorder.
