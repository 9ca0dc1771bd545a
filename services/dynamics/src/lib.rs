//! sepf-dynamics service library (being written).
