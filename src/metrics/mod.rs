//! Flows through planes, pressure probes, gradients, cardiac output, I1 / I2 / IR on slices.
