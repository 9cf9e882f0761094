//! Synthetic experiments.
