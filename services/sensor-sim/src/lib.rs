//! sepf-sensor-sim service library (being written).
