//! loss ops on the GPU.
