//! rl tests.
