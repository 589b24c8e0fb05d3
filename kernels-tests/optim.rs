//! optim tests.
