//! The design-based aortic valve: loaded equilibrium, reference configuration, open state,
//! bicuspid fusion, layers.
