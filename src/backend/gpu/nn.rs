//! nn ops on the GPU.
