//! Networks made elsewhere, converted to this crate's: [`tfjs`] reads a TF.js graph model
//! (`model.json` and its weight shards) into a [`crate::nn::convnet::ConvNet`], which
//! `robokeygen weights from-tfjs` writes as an ordinary weights file ([`crate::weights`]).
//! Kept apart from [`crate::weights`], which is generic file I/O and uses no network
//! module, because a converter's output is a network.

pub mod tfjs;
