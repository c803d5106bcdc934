//! The show on disk: where publishes, drops and results live (the layout), the publishes read as
//! takes, and the path map between hosts.

pub mod character;
pub mod layout;
pub mod paths;
pub mod takes;
