//! (kinetic model: being written)
