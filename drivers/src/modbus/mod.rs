//! Modbus shaker controller and DAQ (being written).
