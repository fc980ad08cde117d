//! Level 3 (relay chain). Work in progress.
