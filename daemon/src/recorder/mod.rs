//! (MCAP recorder: being written)
