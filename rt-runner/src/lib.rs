//! halfcar-hil real-time bench runner: the only crate that touches the OS.
//!
//! See ARCHITECTURE.md for the codemap.

pub mod bench;
pub mod can;
pub mod cli;
pub mod config;
pub mod jitter;
pub mod mcap_log;
pub mod offline;
pub mod paper;
pub mod record;
pub mod rt_loop;
pub mod sched;
pub mod shm;
pub mod timing;
pub mod transport;
