//! The three networks of a face part (docs/design.md, "The learning core") and their training:
//! - the C-VAE ([`cvae`]): values and the emotion condition <-> a latent z;
//! - AudioNet ([`audio_net::AudioNet`]): audio -> z, trained after the C-VAE against its latent and,
//!   through the frozen decoder, onto the values;
//! - KeyNet ([`key_net::KeyNet`]): audio -> per channel a key probability and in/out slopes.
//!
//! [`train::train`] trains every part of a character into a [`bundle::Bundle`];
//! [`crate::infer`] turns a bundle and audio into keys. docs/networks.md has the measurements.

pub mod audio_net;
pub mod bundle;
pub mod condition;
pub mod config;
pub mod cvae;
pub mod data;
pub mod dropout;
pub mod encoder;
pub mod features;
pub mod key_net;
pub mod ridge_head;
pub mod testing;
pub mod train;
pub mod turn;

pub use bundle::Bundle;
pub use config::TrainConfig;
pub use train::{Net, Progress, Silent, TrainInput, train};
