//! optim ops on the CPU.
