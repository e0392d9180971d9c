//! Keysight InfiniiVision oscilloscope over SCPI (being written).
