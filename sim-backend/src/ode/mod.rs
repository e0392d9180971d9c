//! (ODE integrators: being written)
