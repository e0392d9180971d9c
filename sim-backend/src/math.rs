//! nalgebra aliases
