//! Finite differences (being written).
