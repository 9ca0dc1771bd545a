//! sepf-operator service library (being written).
