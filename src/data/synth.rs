//! Synthetic keypoint sampling.
