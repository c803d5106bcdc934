//! The `audio2rig` binary's logic: command line, config, watcher, scheduler, local API.

pub mod cli;
pub mod commands;
pub mod demo;
pub mod evaluate;
pub mod import;
pub mod keys_cmd;
pub mod layout;
pub mod publish_cmd;
pub mod takes;
