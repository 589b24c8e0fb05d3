//! conv ops on the CPU.
