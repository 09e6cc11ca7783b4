//! Pose fitting (rigid fit of FK points to lifted points) and refinement (reprojection LM).
