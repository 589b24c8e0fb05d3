//! optim ops on the GPU.
