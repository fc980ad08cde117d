//! Level 1 (geometric). Work in progress.
