//! halfcar-hil real-time bench runner: the only crate that touches the OS.
//!
//! See ARCHITECTURE.md for the codemap.

pub mod record;
