//! rl ops on the CPU.
