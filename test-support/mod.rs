//! Helpers every test crate shares (`#[path = "../test-support/mod.rs"] mod support;`): scratch
//! folders, the CLI binary, one GPU device per test binary, the validation layer's log.
pub mod cli;
pub mod dirs;
pub mod gpu;
pub mod validation;
