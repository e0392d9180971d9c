//! Phantom .cine reader (being written).
