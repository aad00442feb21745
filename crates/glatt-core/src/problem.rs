//! Problems (being written).
