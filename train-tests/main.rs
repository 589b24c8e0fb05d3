//! The agent and the training loop: updates, backends, gradients, runs, resume, bad input.
mod agent;
mod cli;
mod config;
mod kill;
mod outputs;
mod replay;
mod run;
mod segments;
#[path = "../test-support/mod.rs"]
mod support;
mod views;
