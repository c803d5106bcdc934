//! The `audio2rig` binary's logic: the command line ([`cli`]) dispatching to one module per
//! subcommand ([`commands`]), the show on disk ([`show`]), and the daemon ([`service`]).

pub mod cli;
pub mod commands;
pub mod service;
pub mod show;
