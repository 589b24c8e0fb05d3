//! nn ops on the CPU.
