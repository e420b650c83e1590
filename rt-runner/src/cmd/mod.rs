//! One file per subcommand, named after it. Each parses nothing itself (clap does, in
//! `cli.rs`), runs, prints its own report and returns a [`crate::process::CmdResult`].
//!
//! | file | command |
//! | --- | --- |
//! | `run.rs` | `run`: the closed loop in real time, and the topology dispatch |
//! | `report.rs` (+ `report/read.rs`) | `report`: HTML + SVG figures from an MCAP log |
//! | `compare.rs` | `compare`: a regression gate between two results, tolerances per metric, JUnit |
//! | `info.rs` | `info`: what a run log holds (channels, counts, metadata, trips) |
//! | `example.rs` | `example`: a complete commented config on stdout |
//! | `docs_gen.rs` | `completions`, `manpage`, `schema`: shell completions, manual pages, the config's JSON Schema |
//! | `jitter.rs` | `jitter`: the paced loop alone, against cyclictest |
//! | `margins.rs` | `margins`: delay and gain margins of the designed loop (`plant::margins`) |
//! | `matrix.rs`, `sweep.rs`, `modes.rs` | the offline studies (`crate::offline` computes them) |
//! | `tune.rs` | `tune`: the parameter search and `--evaluate` (`crate::tune` computes them) |
//! | `rig_sim.rs` | `rig-sim`: the emulated rig on a CAN interface |
//! | `ecu_sim.rs` | `ecu-sim`: an emulated controller ECU on a CAN interface (`controller = "can"`) |
//! | `latency.rs` | `latency`: command → feedback round trip against a raw baseline |
//! | `identify.rs` | `identify`: the actuators' H1, a gain/order/delay fit, `actuator-identified.toml` (`crate::identify`) |
//! | `slew_verify.rs` | `slew-verify`: step, ramp and chirp characterisation of a rig |
//! | `watchdog_verify.rs` | `watchdog-verify`: the rig's watchdog reaches a latched safe state in time |
//! | `test_plan.rs` | `test PLAN.toml`: a test plan's steps through the commands' internals (`crate::plan` loads, judges, writes) |
//! | `verdict.rs` | PASS/FAIL criteria, their table and JUnit XML (the two verify commands) |
//! | `controller.rs`, `shm_rig.rs` | the shm peer processes |
//! | `shm_bench.rs` | `shm-bench` and its hidden echo peer |
//! | `arming.rs` | the real-rig guard (`--arm`) of every command that can move a rig |
//! | `args.rs` | argument groups shared by several commands |
//! | `child.rs` | starting `rig-sim` as a child process |

pub(crate) mod args;
pub(crate) mod arming;
pub mod child;
pub(crate) mod compare;
pub(crate) mod controller;
pub mod docs_gen;
pub mod ecu_sim;
pub(crate) mod example;
pub(crate) mod identify;
pub mod info;
pub mod jitter;
pub(crate) mod latency;
pub(crate) mod margins;
pub(crate) mod matrix;
pub(crate) mod modes;
pub mod report;
pub(crate) mod rig_sim;
pub(crate) mod run;
pub(crate) mod shm_bench;
pub(crate) mod shm_rig;
pub(crate) mod slew_verify;
pub(crate) mod study;
pub(crate) mod sweep;
pub(crate) mod test_plan;
pub(crate) mod tune;
pub(crate) mod verdict;
pub mod watchdog_verify;
