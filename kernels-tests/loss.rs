//! loss tests.
