//! Simulators and experiments (DESIGN §6).
