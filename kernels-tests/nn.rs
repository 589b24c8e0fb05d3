//! nn tests.
