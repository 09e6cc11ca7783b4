//! Metrics: ADD, AUC@0.1 (DREAM definitions).
