//! loss ops on the CPU.
