//! The daemon proper (`audio2rig daemon`): its config, shared state, the components that run
//! over it (watch, drops, publishes, scheduler, workers), the local API and its metrics.

pub mod api;
pub mod client;
pub mod config;
pub mod confine;
pub mod daemon;
pub mod drops;
pub mod engine;
pub mod ingest;
pub mod jobs;
pub mod prometheus;
pub mod router;
pub mod scheduler;
pub mod shutdown;
pub mod state;
pub mod status;
pub mod watch;
