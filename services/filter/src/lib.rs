//! sepf-filter service library (being written).
