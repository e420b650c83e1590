//! halfcar-hil real-time bench runner: the only crate that touches the OS.
//!
//! See ARCHITECTURE.md for the codemap.

pub mod bench;
pub mod cli;
pub mod cmd;
pub mod config;
pub mod identify;
pub mod live;
pub mod log;
pub mod margins;
pub mod offline;
pub mod output;
pub(crate) mod paper;
pub mod paper_figures;
pub mod plan;
pub(crate) mod plot;
pub mod process;
pub mod progress;
pub(crate) mod report;
pub mod rt;
pub mod rt_loop;
pub mod stimulus;
pub mod study;
pub(crate) mod supervisor;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
pub mod transport;
pub mod tune;
pub(crate) mod virtual_car;
