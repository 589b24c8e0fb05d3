//! rl ops on the GPU.
