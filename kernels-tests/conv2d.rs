//! conv2d tests.
