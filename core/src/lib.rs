//! The learning core of audio2rig: WAV decoding and features, the animation formats, curve math,
//! metrics and baselines, and (with the networks) training and inference. It knows nothing about
//! folders, queues or SQLite.

pub mod audio;
pub mod baseline;
pub mod character;
pub mod controls;
pub mod coverage;
pub mod curve;
pub mod cv;
pub mod dataset;
pub mod device;
pub mod error;
pub mod eval;
pub mod formats;
pub mod infer;
pub mod limits;
pub mod manner_check;
pub mod metrics;
pub mod nets;
pub mod parallel;
pub mod plot;
pub mod synthetic;

pub use error::{Error, Result};
