//! GPU solver (being written).
