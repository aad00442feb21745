//! Triangle meshes and their mixed finite-element operators (being written).
