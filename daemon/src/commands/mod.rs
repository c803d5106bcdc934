//! One module per subcommand, its clap arguments beside the code that runs it.

pub mod character;
pub mod cv;
pub mod daemon;
pub mod db;
pub mod demo;
pub mod eval;
pub mod import;
pub mod infer;
pub mod jobs;
pub mod keys;
pub mod models;
pub mod publish;
pub mod shared;
pub mod status;
pub mod train;
