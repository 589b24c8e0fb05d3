//! conv ops on the GPU.
